"""The value types' shared helpers: interfaces.replace against dataclasses.replace."""

import dataclasses

import numpy as np
import pytest

from troca_drake.interfaces import replace, value_type


@value_type
class _Pose:
    x: float
    y: float = 0.0
    tags: tuple = ()


@value_type(eq=False)
class _Cached:
    points: np.ndarray

    def total(self):
        t = self.__dict__.get("_total")
        if t is None:
            t = float(self.points.sum())
            object.__setattr__(self, "_total", t)
        return t


@dataclasses.dataclass(frozen=True)
class _Checked:
    x: float

    def __post_init__(self):
        if self.x < 0:
            raise ValueError("x must be >= 0")


def test_replace_makes_what_dataclasses_replace_makes():
    p = _Pose(1.0, 2.0, (3,))
    q = replace(p, y=5.0)
    assert q == dataclasses.replace(p, y=5.0) == _Pose(1.0, 5.0, (3,))
    assert p == _Pose(1.0, 2.0, (3,))             # the original is untouched
    assert type(q) is _Pose and q is not p
    assert replace(p) == p and replace(p) is not p
    with pytest.raises(dataclasses.FrozenInstanceError):
        q.x = 0.0


def test_replace_leaves_the_unusual_cases_to_dataclasses():
    with pytest.raises(TypeError):
        replace(_Pose(1.0), z=2.0)                # not a field
    with pytest.raises(ValueError, match="x must be"):
        replace(_Checked(1.0), x=-1.0)            # __post_init__ still runs
    c = _Cached(np.ones(3))
    assert c.total() == 3.0
    d = replace(c, points=np.ones(4))
    assert d.total() == 4.0                       # the cached total is not carried over
