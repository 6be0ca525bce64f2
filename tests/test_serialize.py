"""jaxmocap.serialize: config dataclasses to and from JSON by their type hints."""

from __future__ import annotations

import dataclasses
import enum
import json
import math
import re
from pathlib import Path
from typing import Literal

import numpy as np
import pytest

import jaxmocap as jm
from jaxmocap.evaluate import MistrackCriteria
from jaxmocap.filter import ParticleFilterConfig
from jaxmocap.frontend.config import BackgroundMethod, FrontendConfig, Unmatched
from jaxmocap.optim.population import CrossEntropyConfig
from jaxmocap.register import GradientConfig, RegistrationConfig
from jaxmocap.render.config import RenderConfig
from jaxmocap.serialize import config_classes, fields_count, from_json, to_json

# -- toy configs covering every supported type -------------------------------------


class Colour(enum.Enum):
    RED = "red"
    GREEN = "green"


@dataclasses.dataclass(frozen=True)
class Inner:
    n: int = 3
    x: float = 1.0
    flag: bool = False

    def __post_init__(self):
        if self.n < 0:
            raise ValueError(f"n must be >= 0, got {self.n}")


@dataclasses.dataclass(frozen=True)
class Simplex:
    kind: Literal["simplex"] = "simplex"
    iters: int = 10


@dataclasses.dataclass(frozen=True)
class Population:
    kind: Literal["population"] = "population"
    size: int = 64
    smoothing: float = 0.7


@dataclasses.dataclass(frozen=True)
class Outer:
    name: str = "a"
    inner: Inner = dataclasses.field(default_factory=Inner)
    maybe: Inner | None = None
    colour: Colour = Colour.RED
    mode: Literal["fast", "slow"] = "fast"
    search: Simplex | Population = dataclasses.field(default_factory=Simplex)
    steps: tuple[float, ...] = (1.0, 2.0)
    size: tuple[int, int] | None = (160, 120)
    pose: str | tuple[tuple[str, float], ...] = "hanging"
    angles: tuple[tuple[str, float], ...] = ()
    budget: float | None = None
    ratio: float = 0.5


@dataclasses.dataclass(frozen=True)
class Deep:
    outer: Outer = dataclasses.field(default_factory=Outer)
    count: int = 1


@dataclasses.dataclass(frozen=True)
class Required:
    a: int
    b: int = 2


FULL = Outer(name="b", inner=Inner(n=5, x=2.5, flag=True), maybe=Inner(n=0, x=-1.0), colour=Colour.GREEN,
             mode="slow", search=Population(size=8, smoothing=0.25), steps=(), size=None,
             pose=(("elbow", 90.0), ("shoulder", -10.5)), angles=(("a", 1.0),), budget=33.0, ratio=2.0)


def _through_json(x):
    return json.loads(json.dumps(to_json(x), allow_nan=False))


@pytest.mark.parametrize("x", [Outer(), FULL, Deep(outer=FULL, count=4), Outer(pose="cactus", size=(1, 2))],
                         ids=["default", "full", "deep", "other"])
def test_round_trip(x):
    assert from_json(type(x), _through_json(x)) == x


def test_to_json_form():
    d = to_json(FULL)
    assert list(d) == [f.name for f in dataclasses.fields(Outer)]
    assert d == {
        "name": "b", "inner": {"n": 5, "x": 2.5, "flag": True}, "maybe": {"n": 0, "x": -1.0, "flag": False},
        "colour": "green", "mode": "slow", "search": {"kind": "population", "size": 8, "smoothing": 0.25},
        "steps": [], "size": None, "pose": {"elbow": 90.0, "shoulder": -10.5}, "angles": {"a": 1.0},
        "budget": 33.0, "ratio": 2.0}
    assert to_json(Outer())["size"] == [160, 120] and to_json(Outer())["pose"] == "hanging"


def test_to_json_numpy():
    d = to_json(Inner(n=np.int64(4), x=np.float32(0.5), flag=np.bool_(True)))
    assert d == {"n": 4, "x": 0.5, "flag": True}
    assert [type(v) for v in d.values()] == [int, float, bool]
    arr = to_json(Outer(steps=np.array([1.5, 2.5])))["steps"]
    assert arr == [1.5, 2.5] and all(type(v) is float for v in arr)
    assert to_json(np.arange(3)) == [0, 1, 2]
    json.dumps(d, allow_nan=False)


@pytest.mark.parametrize("x, path", [
    (Outer(ratio=math.nan), "config.ratio"),
    (Outer(inner=Inner(x=math.inf)), "config.inner.x"),
    (Outer(steps=(1.0, np.float32("nan"))), "config.steps[1]"),
    (Outer(pose=(("elbow", -math.inf),)), "config.pose.elbow"),
])
def test_to_json_rejects_non_finite(x, path):
    with pytest.raises(ValueError, match=re.escape(path) + " must be a finite number"):
        to_json(x)


def test_to_json_rejects_repeated_pair_names():
    with pytest.raises(ValueError, match=r"config\.pose names a setting twice"):
        to_json(Outer(pose=(("elbow", 1.0), ("elbow", 2.0))))


def test_from_json_defaults_and_conversions():
    assert from_json(Outer, {}) == Outer()
    got = from_json(Outer, {"inner": {"n": 7}, "maybe": {"flag": True}, "ratio": 2, "budget": None})
    assert got == Outer(inner=Inner(n=7), maybe=Inner(flag=True), ratio=2.0)
    assert type(got.ratio) is float
    assert from_json(Outer, {"steps": [1, 2.5]}).steps == (1.0, 2.5)
    assert from_json(Outer, {"size": [3, 4]}).size == (3, 4)
    assert from_json(Outer, {"size": None}).size is None
    assert from_json(Required, {"a": 1}) == Required(a=1)


@pytest.mark.parametrize("value", ["green", "GREEN", Colour.GREEN])
def test_enum_by_value_name_or_member(value):
    assert from_json(Outer, {"colour": value}).colour is Colour.GREEN


@pytest.mark.parametrize("value", [{"elbow": 90, "wrist": 1.5}, [["elbow", 90], ["wrist", 1.5]],
                                   (("elbow", 90.0), ("wrist", 1.5))])
def test_pairs_from_object_or_list(value):
    want = (("elbow", 90.0), ("wrist", 1.5))
    assert from_json(Outer, {"pose": value}).pose == want
    assert from_json(Outer, {"angles": value}).angles == want
    assert from_json(Outer, {"pose": "cactus"}).pose == "cactus"


def test_kind_union():
    assert from_json(Outer, {"search": {"kind": "population", "size": 8}}).search == Population(size=8)
    assert from_json(Outer, {"search": {"kind": "simplex", "iters": 2}}).search == Simplex(iters=2)


def test_instances_pass_through():
    assert from_json(Outer, FULL) is FULL
    inner, search = Inner(n=9), Population(size=3)
    got = from_json(Outer, {"inner": inner, "maybe": inner, "search": search, "colour": Colour.GREEN})
    assert got.inner is inner and got.maybe is inner and got.search is search


@pytest.mark.parametrize("data, message", [
    ({"inner": {"n": "many"}}, "config.inner.n must be a whole number, got 'many'"),
    ({"inner": {"n": 2.0}}, "config.inner.n must be a whole number, got 2.0"),
    ({"inner": {"n": True}}, "config.inner.n must be a whole number, got True"),
    ({"inner": {"flag": 1}}, "config.inner.flag must be true or false, got 1"),
    ({"ratio": True}, "config.ratio must be a number, got True"),
    ({"ratio": "1"}, "config.ratio must be a number, got '1'"),
    ({"ratio": float("nan")}, "config.ratio must be a finite number, got nan"),
    ({"name": 3}, "config.name must be a string, got 3"),
    ({"inner": {"foo": 1, "bar": 2}}, "config.inner: unknown setting(s) bar, foo for Inner; known: flag, n, x"),
    ({"inner": 3}, "config.inner must be an object of Inner fields, got 3"),
    ({"inner": {"n": -1}}, "config.inner: n must be >= 0, got -1"),
    ({"maybe": {"n": "x"}}, "config.maybe.n must be a whole number, got 'x'"),
    ({"size": [1, 2, 3]}, "config.size must be a list of 2 items, got 3"),
    ({"size": [1, "b"]}, "config.size[1] must be a whole number, got 'b'"),
    ({"size": "160x120"}, "config.size must be tuple[int, int] or null, got '160x120'"),
    ({"steps": "abc"}, "config.steps must be a list, got 'abc'"),
    ({"steps": [1, "x"]}, "config.steps[1] must be a number, got 'x'"),
    ({"colour": "blue"}, "config.colour must be one of 'red', 'green' (Colour), got 'blue'"),
    ({"mode": "medium"}, "config.mode must be one of 'fast', 'slow', got 'medium'"),
    ({"search": {"kind": "annealing"}},
     "config.search.kind must be one of 'simplex' (Simplex), 'population' (Population), got 'annealing'"),
    ({"search": {"kind": ["simplex"]}}, "config.search.kind must be one of 'simplex' (Simplex)"),
    ({"search": {"iters": 3}}, "config.search must say which settings it holds with \"kind\": one of "
     "'simplex' (Simplex), 'population' (Population)"),
    ({"search": {"kind": "simplex", "size": 3}},
     "config.search: unknown setting(s) size for Simplex; known: iters, kind"),
    ({"search": 5}, "config.search must be an object of the fields of one of 'simplex' (Simplex)"),
    ({"pose": {"elbow": "x"}}, "config.pose.elbow must be a number, got 'x'"),
    ({"pose": [["elbow", 1.0, 2.0]]}, "config.pose[0] must be a list of 2 items, got 3"),
    ({"pose": 5}, "config.pose must be str or tuple[tuple[str, float], ...], got 5"),
    ({"angles": 5}, "config.angles must be an object {name: number} or a list of [name, number] pairs, got 5"),
    ({"budget": "x"}, "config.budget must be float or null, got 'x'"),
])
def test_errors_name_path_and_expectation(data, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        from_json(Outer, data)


def test_errors_at_depth_and_top():
    with pytest.raises(ValueError, match=re.escape("settings.outer.inner.n must be a whole number, got 'many'")):
        from_json(Deep, {"outer": {"inner": {"n": "many"}}}, where="settings")
    with pytest.raises(ValueError, match=re.escape("config must be an object of Outer fields, got [1]")):
        from_json(Outer, [1])
    with pytest.raises(ValueError, match=re.escape("config: missing setting(s) a for Required")):
        from_json(Required, {"b": 1})


def test_fields_count_and_classes():
    assert fields_count(Inner) == 3
    # name, inner (3), maybe (3), colour, mode, search (kind, iters, size, smoothing), steps, size, pose,
    # angles, budget, ratio
    assert fields_count(Outer) == 19
    assert fields_count(Deep) == 20
    assert config_classes(Deep) == [Deep, Outer, Inner, Simplex, Population]
    assert config_classes(Inner) == [Inner]


# -- the project's configs ----------------------------------------------------------

TRACKER_CLASSES = config_classes(jm.TrackerConfig)
STANDALONE = [RegistrationConfig, GradientConfig, ParticleFilterConfig, RenderConfig, MistrackCriteria,
              FrontendConfig, CrossEntropyConfig]


@pytest.mark.parametrize("cls", sorted(set(TRACKER_CLASSES) | set(STANDALONE), key=lambda c: c.__name__),
                         ids=lambda c: c.__name__)
def test_real_defaults_round_trip(cls):
    x = cls()
    assert from_json(cls, _through_json(x)) == x


def test_real_tracker_classes_found():
    assert TRACKER_CLASSES[0] is jm.TrackerConfig
    assert {RegistrationConfig, GradientConfig, ParticleFilterConfig, MistrackCriteria} <= set(TRACKER_CLASSES)
    assert fields_count(RegistrationConfig) == (len(dataclasses.fields(RegistrationConfig)) - 1
                                                + len(dataclasses.fields(GradientConfig)))
    assert fields_count(jm.TrackerConfig) > fields_count(RegistrationConfig) + fields_count(MistrackCriteria)


def test_real_non_default_round_trip():
    half_std = tuple(0.5 * s for s in ParticleFilterConfig().diffusion_std)
    pf = ParticleFilterConfig(n_particles=50, diffusion_std=half_std, deterministic_resampling=False, seed=3)
    reg = RegistrationConfig(region_iters=7, edge_iters=0, simplex_factor=2.0, gradient=GradientConfig(max_steps=3),
                             kinematic_jumps=True)
    # TrackerConfig.render is being retyped (object | None -> RenderConfig): set it only once it is a typed config
    render = {"render": RenderConfig(sigma=0.5)} if RenderConfig in TRACKER_CLASSES else {}
    cfg = jm.TrackerConfig(registration=reg, particle_filter=pf, working_size=None, time_budget_ms=40.0,
                           calibrate=False, mistrack=MistrackCriteria(lost_mm=80.0), progress=False, **render)
    d = _through_json(cfg)
    assert d["registration"]["gradient"]["max_steps"] == 3 and d["working_size"] is None
    assert from_json(jm.TrackerConfig, d) == cfg
    for x in (pf, reg, RenderConfig(sigma=0.5, chunk_size=4),
              FrontendConfig(background_method=BackgroundMethod.MOG2, unmatched=Unmatched.BACKGROUND,
                             skin_prior_hue=(160, 30), clothes_box=(0.1, 0.9, 1.2, 1.0), open_px=5),
              CrossEntropyConfig(population=16, elite=4, restart_std_factors=(1.0,))):
        assert from_json(type(x), _through_json(x)) == x


def test_real_errors():
    with pytest.raises(ValueError, match=re.escape(
            "config.registration.gradient.max_steps must be a whole number, got 'many'")):
        from_json(RegistrationConfig, {"gradient": {"max_steps": "many"}}, where="config.registration")
    known = ", ".join(sorted(f.name for f in dataclasses.fields(RegistrationConfig)))
    with pytest.raises(ValueError, match=re.escape(
            f"config.registration: unknown setting(s) foo for RegistrationConfig; known: {known}")):
        from_json(RegistrationConfig, {"foo": 1}, where="config.registration")
    with pytest.raises(ValueError, match=re.escape("config.render must be an object of RenderConfig fields, got 3")):
        from_json(RenderConfig, 3, where="config.render")
    with pytest.raises(ValueError, match=re.escape("config.render: RenderConfig.sigma must be >= 0")):
        from_json(RenderConfig, {"sigma": -1}, where="config.render")
    with pytest.raises(ValueError, match=re.escape("config.background_method must be one of 'gradient_chroma'")):
        from_json(FrontendConfig, {"background_method": "sobel"})
    assert from_json(FrontendConfig, {"background_method": "mog2", "skin_box": [0.5, 1]}) == FrontendConfig(
        background_method=BackgroundMethod.MOG2, skin_box=(0.5, 1.0))
    with pytest.raises(ValueError, match=re.escape("config.skin_prior_hue must be a list of 2 items")):
        from_json(FrontendConfig, {"skin_prior_hue": [1, 2, 3]})


# -- every config class, every field away from its default ----------------------------

#: values for fields whose perturbed default would not be valid (a choice among names)
_NON_DEFAULT = {("CalibrationConfig", "start_pose"): "cactus", ("ParticleFilterConfig", "estimate"): "mean",
                ("TrackerConfig", "arm_network"): str(Path(jm.__file__).parent / "data" / "armnet.npz")}


def _perturbed(tp, default, owner: str, name: str):
    """A valid value of type ``tp`` other than ``default`` (derived from it)."""
    import enum
    import types
    import typing

    if (owner, name) in _NON_DEFAULT:
        return _NON_DEFAULT[(owner, name)]
    members = typing.get_args(tp) if typing.get_origin(tp) in (typing.Union, types.UnionType) else ()
    if members:
        if default is None:  # an optional field: a value of its first typed member
            m = next(m for m in members if m is not type(None))
            return _non_default(m) if dataclasses.is_dataclass(m) else _perturbed(m, _sample(m), owner, name)
        m = next(m for m in members if m is not type(None) and isinstance(default, typing.get_origin(m) or m))
        return _perturbed(m, default, owner, name)
    if dataclasses.is_dataclass(tp):
        return _non_default(tp)
    if isinstance(default, bool):
        return not default
    if isinstance(default, enum.Enum):
        return next(m for m in type(default) if m is not default)
    if isinstance(default, int):
        return default + 1
    if isinstance(default, float):
        return default * 1.05 + 0.01
    if isinstance(default, tuple):
        args = typing.get_args(tp)
        return tuple(_perturbed(args[0] if args[-1] is ... else args[i], v, owner, name)
                     for i, v in enumerate(default))
    raise AssertionError(f"no non-default value for {owner}.{name} ({tp}); add one to _NON_DEFAULT")


def _sample(tp):
    """A default-like value of a plain type, for optional fields whose default is None."""
    import typing

    if typing.get_origin(tp) is tuple:
        return tuple(_sample(a) for a in typing.get_args(tp))
    return {float: 1.0, int: 100, bool: False, str: ""}[tp]


def _non_default(cls):
    """An instance of config class ``cls`` with every field away from its default (nested
    configs too; a ``kind`` discriminator keeps its value)."""
    import typing

    hints, base, kw = typing.get_type_hints(cls), cls(), {}
    for f in dataclasses.fields(cls):
        if not f.init or f.name == "kind":
            continue
        kw[f.name] = _perturbed(hints[f.name], getattr(base, f.name), cls.__name__, f.name)
    return cls(**kw)


ALL_CLASSES = sorted(set(TRACKER_CLASSES) | set(STANDALONE), key=lambda c: c.__name__)


@pytest.mark.parametrize("cls", ALL_CLASSES, ids=lambda c: c.__name__)
def test_every_config_class_with_every_field_changed_round_trips(cls):
    x = _non_default(cls)
    base = cls()
    changed = [f.name for f in dataclasses.fields(cls) if f.init and f.name != "kind"
               and getattr(x, f.name) != getattr(base, f.name)]
    assert changed == [f.name for f in dataclasses.fields(cls) if f.init and f.name != "kind"]
    y = from_json(cls, _through_json(x))
    assert y == x and type(y) is cls


def test_the_union_members_round_trip_in_their_field():
    """Each member of a kind-discriminated union round-trips in the field that holds it
    (the default member is covered above; here the others)."""
    from jaxmocap.calibrate import CalibrationConfig, PopulationShapeSearch

    for shape in (_non_default(PopulationShapeSearch), None):
        cfg = jm.TrackerConfig(calibration=CalibrationConfig(shape=shape))
        assert from_json(jm.TrackerConfig, _through_json(cfg)) == cfg
    assert PopulationShapeSearch in ALL_CLASSES or PopulationShapeSearch in config_classes(jm.TrackerConfig)
