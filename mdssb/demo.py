"""The library end to end on synthetic data: ``python -m mdssb.demo``.

Generates a paper-like expert library (110 extractions following Table I), preprocesses
it, fits MDSSB with a threshold chosen from the data, prints the primitives and the
prevalence table with confidence intervals, writes the figures, and labels a synthetic
student's recording live with the streaming labeller.
"""

from __future__ import annotations

import argparse
import os
import textwrap
import time

import numpy as np

from . import CHANNEL_LABELS, MDSSB, analysis, preprocess_many, synthetic
from .stream import StreamingLabeller
from .teeth import tooth

__all__ = ["format_table", "main"]


def format_table(rows, header, indent: str = "") -> str:
    """Rows as plain-text columns under a header (also used by ``mdssb demo``).

    Examples
    --------
    >>> from mdssb.demo import format_table
    >>> print(format_table([(0, "twist", 23), (1, "rock", 31)], ("primitive", "kind", "n")))
    primitive  kind   n
    ---------  -----  --
    0          twist  23
    1          rock   31
    """
    widths = [max(len(str(r[i])) for r in [header, *rows]) for i in range(len(header))]
    lines = ["  ".join(str(h).ljust(w) for h, w in zip(header, widths, strict=True)),
             "  ".join("-" * w for w in widths)]
    lines += ["  ".join(str(c).ljust(w) for c, w in zip(r, widths, strict=True)) for r in rows]
    return "\n".join(indent + line for line in lines)


def main(argv=None) -> int:
    """Run the demo with command-line arguments ``argv`` (default ``sys.argv[1:]``).

    Parameters
    ----------
    argv : list of str, optional
        ``--extractions N`` (110), ``--seed S`` (0), ``--figures FOLDER``
        (``demo-output``).

    Returns
    -------
    int
        0, the process's exit status.

    Examples
    --------
    A whole run takes seconds (a library, a fit with its stability report, five
    figures and a live session), so it is not run here:

    >>> from mdssb.demo import main
    >>> main(["--extractions", "24", "--figures", "demo-output"])  # doctest: +SKIP
    Expert library: 24 synthetic extractions (premolar: 5, incisor: 8, molar: 8, canine: 3)
    ...
    0
    """
    parser = argparse.ArgumentParser(prog="python -m mdssb.demo", description=__doc__)
    parser.add_argument("--extractions", type=int, default=110)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--figures", default="demo-output", help="folder for the figures")
    args = parser.parse_args(argv)

    started = time.perf_counter()
    library = synthetic.library(args.extractions, seed=args.seed)
    groups = [e.group for e in library]
    print(f"Expert library: {len(library)} synthetic extractions "
          f"({', '.join(f'{g}: {groups.count(g)}' for g in dict.fromkeys(groups))})")
    features = preprocess_many(library)
    model = MDSSB(m_sim="auto").fit(features, preprocessing={"channels": ["rx", "ry", "rz"]})
    stab = model.stability_
    print(f"Fitted in {time.perf_counter() - started:.1f} s: m_sim chosen {model.m_sim_:.5f}, "
          f"{len(model.clusters_)} clusters, {len(model.primitives_)} primitives; "
          + (f"label agreement over bootstrap resamples ARI {stab['bootstrap_ari_mean']:.2f}"
             f" +- {stab['bootstrap_ari_std']:.2f}" if stab["bootstrap_ari_mean"] is not None
             else "no bootstrap: one recording cannot be resampled"))
    print()
    print(format_table(
        [(p.name, len(p.instances), f"{p.duration_s['median']:.1f} s",
          ", ".join(f"{CHANNEL_LABELS.get(c, c).split(' (')[0]} {s:.0%}"
                    for c, s in p.energy_share.items()),
          "-".join(map(str, p.labels)))
         for p in model.primitives_],
        ("primitive", "instances", "median length", "motion energy", "clusters"),
    ))
    print()
    kinds = [p.kind for p in model.primitives_]
    prevalence = analysis.prevalence(model.sample_labels_, groups, len(kinds))
    for title, table, names in (
            ("Prevalence: share of each group's motion each primitive explains",
             prevalence, [p.name for p in model.primitives_]),
            ("By movement: the primitives of one kind together",
             experts := analysis.prevalence_by_movement(model.sample_labels_, groups, kinds),
             [analysis.movement_label(k) for k in analysis.movements(kinds)])):
        rows = [(name, *(f"{table['values'][g][k]:.0%} [{table['ci_low'][g][k]:.0%}-"
                         f"{table['ci_high'][g][k]:.0%}]" for k in range(len(names))),
                 f"{table['unexplained'][g]:.0%} [{table['unexplained_ci_low'][g]:.0%}-"
                 f"{table['unexplained_ci_high'][g]:.0%}]")
                for g, name in enumerate(table["groups"])]
        print(f"{title} (95% bootstrap interval over extractions):")
        print(format_table(rows, ("group", *names, "unexplained")))
        print()
    for warning in analysis.evidence_warnings(groups, model.primitives_, prevalence):
        print(f"! {warning['message']}")

    try:
        from . import plots
    except ImportError as exc:
        print(f"\nFigures skipped: {exc}")
    else:
        os.makedirs(args.figures, exist_ok=True)
        for name in ("library", "prevalence", "fourier", "occurrence", "segmentation-0"):
            fig = plots.figure(name, model, features, groups)
            plots.save(fig, os.path.join(args.figures, f"{name}.png"))
        print(f"\nFigures written to {os.path.abspath(args.figures)}/")

    student = synthetic.student_session(11, seed=args.seed + 1)
    print(f"\nLive: a student extracting {tooth(11).name} ({len(student.t)} samples, "
          f"{student.t[-1] - student.t[0]:.0f} s), labelled as the samples arrive:")
    labeller = StreamingLabeller(model, tooth_frame=student.tooth_frame)
    events = []
    for i in range(0, len(student.t), 10):  # 10 samples a message, as a rig sends them
        j = i + 10
        events += labeller.push(student.t[i:j], student.position[i:j], student.quaternion[i:j],
                                student.force[i:j], student.torque[i:j])
    events += labeller.end()
    segments = [e["cluster"] for e in events if e["type"] == "segment"]
    print("  windows (cluster, . none; for researchers):",
          " ".join("." if c < 0 else str(c) for c in segments))
    found = sorted((e for e in events if e["type"] == "primitive"), key=lambda e: e["start"])
    for e in found:
        print(f"  {e['t_start'] - student.t[0]:5.1f}-{e['t_end'] - student.t[0]:5.1f} s  "
              f"{e['name']}")
    explained = np.zeros(len(model.primitives_))
    for e in found:
        explained[e["primitive"]] += e["end"] - e["start"]
    report = analysis.feedback(explained, len(segments) * model.l_seg, model.primitives_,
                               experts, 11, final=True)
    print("\nFeedback:")
    for sentence in (report["sentences"][0], report["summary"]):  # the advice, the summary
        print(textwrap.fill(sentence, width=88, initial_indent="  ", subsequent_indent="  "))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
