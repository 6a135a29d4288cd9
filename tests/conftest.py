import os

import pytest

from mdssb import MDSSB, preprocess_many, synthetic

# Every service a test starts (in process or as a child) listens for Zenoh on a free
# loopback port, never on Zenoh's default one.
os.environ["MDSSB_ZENOH_LISTEN"] = "tcp/127.0.0.1:0"
os.environ["MDSSB_ZENOH_CONNECT"] = ""
os.environ["MDSSB_ZENOH_MULTICAST"] = "false"
# One labelling process each (the default, one per core, would make every service as
# many processes as the machine has cores); tests/service/live/test_processes.py runs
# several.
os.environ["MDSSB_LIVE_PROCESSES"] = "1"


@pytest.fixture(scope="session")
def expert_library():
    return synthetic.library(60, seed=3)


@pytest.fixture(scope="session")
def expert_features(expert_library):
    return preprocess_many(expert_library)


@pytest.fixture(scope="session")
def expert_groups(expert_library):
    return [e.group for e in expert_library]


@pytest.fixture(scope="session")
def fitted(expert_features):
    return MDSSB(m_sim="auto", n_bootstrap=4).fit(expert_features)


def pytest_collection_modifyitems(items):
    # The tests marked first start first: the soak holds one of make test's two workers
    # for minutes while the other takes the rest, instead of running on alone at the end.
    items.sort(key=lambda item: item.get_closest_marker("first") is None)
