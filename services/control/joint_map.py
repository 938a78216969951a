"""Which learned joint stands for which of the mechanism's command joints, and how their values relate: the
learned values are relative to the model's reference configuration, with the learned axis sign, so
``q_command = sign * q_learned + offset``. Found from a probe (no ground truth): each command joint moved by a
small step while the other joints stand; the learned joint whose estimate follows that step one to one is its.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from shared.messages import JointState

GAIN_RANGE = (0.75, 1.33)  # |estimated step / commanded step| of a joint and the one it stands for
CROSSTALK = 0.25  # at most this share of a step shows in another learned joint


class MapError(ValueError):
    """A probe from which the joints cannot be matched; the message says why."""


@dataclass(frozen=True)
class JointMap:
    """Learned joint ``i`` (of ``model_names``, those of model ``model_version``) stands for command joint
    ``joint[i]`` (of ``command_names``): ``q_command = sign[i] * q_learned[i] + offset[i]``."""

    model_names: list[str]
    command_names: list[str]
    joint: np.ndarray  # (I,) int
    sign: np.ndarray  # (I,) +-1
    offset: np.ndarray  # (I,)
    model_version: str

    def fits(self, state: JointState) -> bool:
        """Whether estimate ``state`` is of the model this map was probed with (a rollback or a newly learned
        model can renumber, add or turn the learned joints)."""
        return state.model_version == self.model_version and list(state.name) == self.model_names

    def to_command(self, q_learned: np.ndarray) -> np.ndarray:
        """The command joints' values (Jc,) from learned values (I,); NaN for those no learned joint stands for."""
        out = np.full(len(self.command_names), np.nan)
        out[self.joint] = self.sign * np.asarray(q_learned, float) + self.offset
        return out

    @property
    def mapped(self) -> np.ndarray:
        """(Jc,) bool: the command joints a learned joint stands for (the ones the servo can close a loop on)."""
        out = np.zeros(len(self.command_names), bool)
        out[self.joint] = True
        return out


def fit_map(
    model_version: str,
    model_names: list[str],
    command_names: list[str],
    command0: np.ndarray,
    learned0: np.ndarray,
    steps: np.ndarray,
    learned: np.ndarray,
) -> JointMap:
    """The map from a probe of model ``model_version``: at command values ``command0`` (Jc,) the estimate was ``learned0`` (I,); after
    moving command joint ``m`` alone by ``steps[m]``, the estimate was ``learned[m]`` (Jc, I). Each learned joint
    is matched one to one to the command joint whose step it follows (by the largest responses); the match must
    follow the step within ``GAIN_RANGE`` and show under ``CROSSTALK`` of the other steps. Raises
    :class:`MapError`."""
    steps = np.asarray(steps, float)
    response = (np.asarray(learned, float) - np.asarray(learned0, float)) / steps[:, None]  # (Jc, I)
    if not np.isfinite(response).all():
        raise MapError("an estimate of the probe did not see every learned joint")
    rows, cols = linear_sum_assignment(-np.abs(response))
    joint = np.full(len(model_names), -1)
    joint[cols] = rows
    if (joint < 0).any():
        missing = [model_names[i] for i in np.flatnonzero(joint < 0)]
        raise MapError(f"learned joints {missing} follow none of the command joints {command_names}")
    gain = response[joint, np.arange(len(model_names))]
    for i, g in enumerate(gain):
        name, cmd = model_names[i], command_names[joint[i]]
        if not GAIN_RANGE[0] <= abs(g) <= GAIN_RANGE[1]:
            raise MapError(f"learned joint {name} moved {abs(g):.2f} times the step of {cmd}: not one to one")
        others = np.delete(np.abs(response[:, i]), joint[i])
        if others.size and others.max() > CROSSTALK:
            raise MapError(f"learned joint {name} follows {cmd} but also moves with another joint ({others.max():.2f})")
    sign = np.sign(gain)
    offset = np.asarray(command0, float)[joint] - sign * np.asarray(learned0, float)
    return JointMap(list(model_names), list(command_names), joint, sign, offset, model_version)
