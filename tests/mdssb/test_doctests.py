"""The Examples in mdssb's docstrings run as written, and the public API keeps them."""

from __future__ import annotations

import doctest
import importlib
import importlib.util
import inspect
import pkgutil

import pytest

import mdssb

MODULES = ["mdssb", *sorted(f"mdssb.{m.name}" for m in pkgutil.iter_modules(mdssb.__path__))]

# Every public function and class of these modules shows an example.
DOCUMENTED = ("mdssb", "mdssb.analysis", "mdssb.demo", "mdssb.mining", "mdssb.plots",
              "mdssb.stream", "mdssb.synthetic", "mdssb.teeth")

FLAGS = doctest.NORMALIZE_WHITESPACE | doctest.ELLIPSIS


def _module(name: str):
    if name == "mdssb.plots":
        pytest.importorskip("matplotlib")
    return importlib.import_module(name)


@pytest.mark.parametrize("name", MODULES)
def test_examples_run(name):
    module = _module(name)
    runner = doctest.DocTestRunner(optionflags=FLAGS)
    report: list[str] = []
    for test in doctest.DocTestFinder().find(module, name):
        runner.run(test, out=report.append)
    assert runner.failures == 0, "".join(report)


def _public(module) -> list[tuple[str, object]]:
    """The functions and classes a module exports (its ``__all__``)."""
    objects = [(n, getattr(module, n)) for n in module.__all__]
    return [(n, obj) for n, obj in objects if inspect.isfunction(obj) or inspect.isclass(obj)]


def test_every_public_function_and_class_has_an_example():
    parser = doctest.DocTestParser()
    missing, checked = [], 0
    for name in DOCUMENTED:
        if name == "mdssb.plots" and importlib.util.find_spec("matplotlib") is None:
            continue
        module = importlib.import_module(name)
        for attr, obj in _public(module):
            checked += 1
            doc = inspect.getdoc(obj) or ""
            if "Examples\n--------" not in doc or not parser.get_examples(doc):
                missing.append(f"{name}.{attr}")
    assert checked > 50  # the walk found the API, not an empty list
    assert not missing, f"no Examples section with an example: {', '.join(missing)}"
