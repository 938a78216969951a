"""Fixtures of the fault suite: small learned models of synthetic mechanisms (no rendering)."""

import pytest

from services.structure.learn import learn
from services.structure.model import build_model
from tests.unit.structure.synthetic import Joint, chain


@pytest.fixture(scope="session")
def two_joint_model():
    m = chain([Joint("revolute", (0, 0, 1), (0, 0, 0.15)), Joint("revolute", (0, 1, 0), (0, 0, 0.45), cycles=1.5)])
    return m, build_model(learn(m.tracks), m.tracks, [])


@pytest.fixture(scope="session")
def one_joint_model():
    m = chain([Joint("revolute", (0, 0, 1), (0, 0, 0.15))])
    return m, build_model(learn(m.tracks), m.tracks, [])
