"""The keys of each mechanism (issue 23, part 3): the default one's are today's, a named one's the same under
``obik/<mechanism>/``, and no name that is none, or would collide with the default's keys, names a mechanism."""

import pytest

from shared import topics
from shared.messages import InvalidName


def test_the_default_mechanism_keeps_the_un_prefixed_keys():
    for name in (None, ""):
        keys = topics.mechanism_keys(name)
        assert keys is topics.DEFAULT
        assert (keys.model, keys.model_latest, keys.joints) == ("obik/model", "obik/model/latest", "obik/joints")
        assert (keys.sim_frames, keys.sim_live, keys.tracks) == (
            "obik/sim/frames",
            "obik/sim/live",
            "obik/tracker/tracks",
        )
        assert keys.model_version("v1") == "obik/model/versions/v1" and keys.model_current == "obik/model/current"
        assert keys.run_status("sim") == "obik/run/status/sim" and keys.service("api") == "obik/service/api"
    assert (topics.MODEL, topics.SIM_CONTROL, topics.RUN_STATUS_ALL) == (
        "obik/model",
        "obik/sim/control",
        "obik/run/status/**",
    )


def test_a_named_mechanisms_keys_are_under_its_name():
    keys = topics.mechanism_keys("crane-2")
    assert keys.root == "obik/crane-2"
    assert [keys.model, keys.model_latest, keys.joints, keys.model_versions, keys.model_current] == [
        "obik/crane-2/model",
        "obik/crane-2/model/latest",
        "obik/crane-2/joints",
        "obik/crane-2/model/versions",
        "obik/crane-2/model/current",
    ]
    assert [keys.sim_frames, keys.sim_rig, keys.sim_control, keys.sim_live, keys.sim_command, keys.tracks] == [
        "obik/crane-2/sim/frames",
        "obik/crane-2/sim/rig",
        "obik/crane-2/sim/control",
        "obik/crane-2/sim/live",
        "obik/crane-2/sim/command",
        "obik/crane-2/tracker/tracks",
    ]
    assert keys.model_version("v1") == "obik/crane-2/model/versions/v1"
    assert keys.model_version_all == "obik/crane-2/model/versions/*"
    assert keys.run_status("structure") == "obik/crane-2/run/status/structure"
    assert keys.run_status_all == "obik/crane-2/run/status/**"
    assert keys.service("api") == "obik/crane-2/service/api" and keys.service_name(keys.service("api")) == "api"
    assert keys.services_all == "obik/crane-2/service/**"
    assert topics.ANY_MECHANISM.model == "obik/*/model"


def test_no_two_mechanisms_share_a_key():
    """A mechanism's keys never meet the default one's, nor another mechanism's: the names of the default one's
    first level (obik/model, obik/sim, ...) are reserved."""
    for reserved in sorted(topics.RESERVED):
        with pytest.raises(InvalidName, match="reserved"):
            topics.mechanism_keys(reserved)
    a, b = topics.mechanism_keys("a"), topics.mechanism_keys("b")
    fields = [p for p in dir(topics.Keys) if isinstance(getattr(topics.Keys, p), property)]
    default = {getattr(topics.DEFAULT, f) for f in fields}
    assert not {getattr(a, f) for f in fields} & default and not {getattr(a, f) for f in fields} & {
        getattr(b, f) for f in fields
    }


BAD = [
    ("slash", "a/b"),
    ("dot dot", ".."),
    ("hidden", ".crane"),
    ("overlong", "m" * 65),
    ("glob", "*"),
    ("space", "a b"),
    ("zenoh verbatim", "$*"),
    ("not a string", 3),
]


@pytest.mark.parametrize(("label", "name"), BAD, ids=[b[0] for b in BAD])
def test_bad_mechanism_names_are_refused_naming_the_problem(label, name):
    with pytest.raises(InvalidName, match=r"invalid mechanism .*use 1-64 letters"):
        topics.check_mechanism(name)
    assert topics.check_mechanism("m" * 64) == "m" * 64
