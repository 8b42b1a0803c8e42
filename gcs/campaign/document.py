"""The campaign document (YAML or JSON): axes whose every combination, or a seeded sample of them, is a task.

A mission campaign (``kind: missions``, the default) flies every map of its ``scenarios`` in every
formation, set of vehicle types, wind, method, predictor and seed; a training campaign
(``kind: training``) flies training data and trains a predictor network for every vehicle type,
network, training setting and seed. See docs/campaigns.md for every field.

A task is a plain JSON-able mapping, its key a hash of it: the same document gives the same tasks
with the same keys on any machine, which is what lets a rerun skip what is already done. A
scenario file's whole document is part of its tasks, so editing the file makes new tasks.
"""

from __future__ import annotations

import hashlib
import itertools
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, BeforeValidator, ConfigDict, Discriminator, Field, Tag, ValidationError

from gcs.core.configfile import DocumentError, read_document
from gcs.core.methods import METHOD_NAMES, METHODS, NETWORKS, PREDICTORS
from gcs.core.scenario import ScenarioError, load_scenario
from gcs.core.settings import CONFIGS, find_scenario
from gcs.core.vehicle_types import load_vehicle_types
from gcs.planning.map_suite import CLASSES
from gcs.vehicle.disturbance import Disturbances

MAX_TASKS = 1_000_000  # a document that expands to more is a mistake (a grid of many long axes), not a campaign
WIND_FOLDER = CONFIGS / "wind"
CAMPAIGN_FOLDER = CONFIGS / "campaigns"  # the packaged documents, found by name


class CampaignError(DocumentError):
    """An invalid campaign document: ``errors`` lists (field path, message) pairs."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


def _seed_range(value: Any) -> Any:
    """``7`` is seeds 0-6 (a count); a list is those seeds."""
    if isinstance(value, int) and not isinstance(value, bool):
        if not 1 <= value <= 100_000:
            raise ValueError(f"a count of seeds is 1 to 100000, not {value}")
        return list(range(value))
    return value


Seeds = Annotated[list[Annotated[int, Field(ge=0, lt=2**31)]], Field(min_length=1, max_length=100_000),
                  BeforeValidator(_seed_range)]


def _all_classes(value: Any) -> Any:
    return list(CLASSES) if value == "all" else [value] if isinstance(value, str) else value


class MapClasses(_Strict):
    """Seeded maps of the map suite's classes (gcs.planning.map_suite): one class, a list of them, or ``all``."""

    map_class: Annotated[list[Literal[CLASSES]], Field(min_length=1), BeforeValidator(_all_classes)]
    seeds: Seeds = [0]


class RandomFieldSettings(_Strict):
    seeds: Seeds = [0]
    size: Annotated[float, Field(ge=60, le=1000)] = 120.0  # m, the square field's side
    cylinders: Annotated[int, Field(ge=0, le=200)] = 10


class RandomFields(_Strict):
    """Seeded random fields of cylinders (gcs.planning.random_fields)."""

    random_field: RandomFieldSettings


class ScenarioFile(_Strict):
    """A scenario file, or a name in the scenario folders."""

    scenario: Annotated[str, Field(min_length=1)]


def _source_kind(value: Any) -> str | None:
    if isinstance(value, dict):
        return next((k for k in ("map_class", "random_field", "scenario") if k in value), None)
    return "scenario" if isinstance(value, str) else None


Source = Annotated[Annotated[MapClasses, Tag("map_class")] | Annotated[RandomFields, Tag("random_field")]
                   | Annotated[ScenarioFile, Tag("scenario")],
                   Discriminator(_source_kind, custom_error_type="source",
                                 custom_error_message="a source is {map_class: ...}, {random_field: ...} or "
                                 "{scenario: FILE-OR-NAME}")]


class WindFile(_Strict):
    """A disturbance file (``calm``, a packaged name such as ``gusty``, or a path) with its forces times ``level``."""

    file: Annotated[str, Field(min_length=1)]
    level: Annotated[float, Field(ge=0, le=10, allow_inf_nan=False)] = 1.0

    @property
    def label(self) -> str:
        name = Path(self.file).stem
        return name if self.level == 1.0 else f"{name}x{self.level:g}"


def _wind_file(value: Any) -> Any:
    return {"file": value} if isinstance(value, str) else value


class FormationOffsets(_Strict):
    """Offsets that replace a scenario's formation geometry, vehicle by vehicle (its types stay)."""

    name: Annotated[str, Field(min_length=1, max_length=60)]
    offsets: Annotated[list[Annotated[list[float], Field(min_length=3, max_length=3)]], Field(min_length=1)]


class Sample(_Strict):
    """``count`` tasks drawn from the whole grid without repeats by ``seed`` (in the grid's order)."""

    count: Annotated[int, Field(ge=1, le=MAX_TASKS)]
    seed: Annotated[int, Field(ge=0)] = 0


class _Campaign(_Strict):
    name: Annotated[str, Field(min_length=1, max_length=100, pattern=r"^[A-Za-z0-9_.-]+$")]
    description: Annotated[str, Field(max_length=2000)] = ""
    seeds: Seeds = [0]
    sample: Sample | None = None
    worst: Annotated[int, Field(ge=0, le=100)] = 5  # tasks the report shows worst first


class MissionCampaign(_Campaign):
    kind: Literal["missions"] = "missions"
    scenarios: Annotated[list[Source], Field(min_length=1)]
    winds: Annotated[list[Annotated[WindFile, BeforeValidator(_wind_file)]], Field(min_length=1)] = [
        WindFile(file="calm")]
    methods: Annotated[list[Literal[METHOD_NAMES]], Field(min_length=1)] = ["proposed"]
    predictors: Annotated[list[Literal[PREDICTORS]], Field(min_length=1)] | None = None  # None: each scenario's
    formations: Annotated[list[FormationOffsets], Field(min_length=1)] | None = None  # None: each scenario's
    types: Annotated[list[Annotated[list[str], Field(min_length=1)]], Field(min_length=1)] | None = None
    time_limit: Annotated[float, Field(gt=0, le=3600)] | None = None  # s; None: each scenario's
    flight: Literal["offline", "mavlink"] = "offline"
    record: Literal["none", "failed", "all"] = "all"  # whose recording is kept; the worst are recorded anyway


class DataSettings(_Strict):
    """What each training task flies to learn from (gcs datagen)."""

    trajectories: Annotated[int, Field(ge=2, le=10_000)] = 40
    duration: Annotated[float, Field(gt=0, le=600)] = 20.0
    wind: Annotated[str, Field(min_length=1)] = "gusty"
    wind_levels: Annotated[list[Annotated[float, Field(ge=0, le=10)]], Field(min_length=1)] = [0.0, 0.5, 1.0]


class TrainingCampaign(_Campaign):
    kind: Literal["training"]
    vehicle_types: Annotated[list[str], Field(min_length=1)]
    networks: Annotated[list[Literal[NETWORKS]], Field(min_length=1)] = ["cnn_lstm"]
    data: DataSettings = DataSettings()
    # each one a gcs train setting (epochs, batch, lr, window, samples_per_epoch, ...) over the defaults
    settings: Annotated[list[dict[str, float | int | bool]], Field(min_length=1)] = [{}]


def _campaign_kind(value: Any) -> str | None:
    return value.get("kind", "missions") if isinstance(value, dict) else getattr(value, "kind", None)


Campaign = Annotated[Annotated[MissionCampaign, Tag("missions")] | Annotated[TrainingCampaign, Tag("training")],
                     Discriminator(_campaign_kind, custom_error_type="kind",
                                   custom_error_message="kind is missions (the default) or training")]


class _Document(BaseModel):
    campaign: Campaign


@dataclass(frozen=True)
class Task:
    """One mission or one training: ``params`` is everything a worker needs, ``key`` its hash."""

    key: str
    params: dict


def task(params: dict) -> Task:
    return Task(hashlib.sha256(json.dumps(params, sort_keys=True).encode()).hexdigest()[:16], params)


def _wind(w: WindFile) -> tuple[str, dict | None]:
    """(label, the disturbances as a document) of a wind entry; ``calm`` is none."""
    if w.file == "calm":
        return "calm", None
    path = Path(w.file)
    if not path.is_file() and path.parent == Path(".") and (WIND_FOLDER / f"{w.file}.yaml").is_file():
        path = WIND_FOLDER / f"{w.file}.yaml"
    from gcs.prediction.datagen import scaled

    return w.label, scaled(Disturbances.load(path), w.level).model_dump(mode="json")


def _maps(source, at: str, errors: list) -> list[dict]:
    """Every map of one source: its class, name and seed, and how a worker builds it."""
    if isinstance(source, MapClasses):
        return [{"class": kind, "map_name": f"{kind}-{s}", "map_seed": s, "map": {"map_class": kind, "seed": s}}
                for kind in source.map_class for s in source.seeds]
    if isinstance(source, RandomFields):
        f = source.random_field
        return [{"class": "random_field", "map_name": f"random-{s}", "map_seed": s,
                 "map": {"random_field": s, "size": f.size, "cylinders": f.cylinders}} for s in f.seeds]
    try:
        scenario = load_scenario(find_scenario(source.scenario))
    except FileNotFoundError as exc:
        errors.append((f"{at}.scenario", str(exc)))
        return []
    except ScenarioError as exc:
        errors.append((f"{at}.scenario", str(exc)))
        return []
    return [{"class": scenario.name, "map_name": scenario.name, "map_seed": None,
             "map": {"scenario": scenario.model_dump(mode="json")}}]


def _mission_tasks(c: MissionCampaign) -> list[Task]:
    errors: list[tuple[str, str]] = []
    maps = [m for k, s in enumerate(c.scenarios) for m in _maps(s, f"scenarios.{k}", errors)]
    winds = []
    for k, w in enumerate(c.winds):
        try:
            winds.append(_wind(w))
        except ValueError as exc:  # a missing file, bad YAML or a field out of range, each naming the file
            errors.append((f"winds.{k}.file", str(exc)))
    known = load_vehicle_types()
    for k, names in enumerate(c.types or []):
        errors += [(f"types.{k}.{j}", f"unknown vehicle type {n!r} (have {', '.join(known)})")
                   for j, n in enumerate(names) if n not in known]
    if errors:
        raise CampaignError(errors)
    pairs = [(m, p) for m in c.methods for p in (
        [METHODS[m].predictor] if METHODS[m].predictor else c.predictors or [None])]
    grid = itertools.product(maps, c.formations or [None], c.types or [None], winds, pairs, c.seeds)
    return [task({"kind": "mission", **where, "formation": None if f is None else f.name,
                  "offsets": None if f is None else f.offsets, "types": types, "wind": label,
                  "disturbances": disturbances, "method": method, "predictor": predictor, "seed": seed,
                  "time_limit": c.time_limit, "flight": c.flight, "record": c.record})
            for where, f, types, (label, disturbances), (method, predictor), seed in grid]


def _training_tasks(c: TrainingCampaign) -> list[Task]:
    known = load_vehicle_types()
    errors = [(f"vehicle_types.{k}", f"unknown vehicle type {n!r} (have {', '.join(known)})")
              for k, n in enumerate(c.vehicle_types) if n not in known]
    from gcs.prediction.evaluation import ROLLOUT_SECONDS
    from gcs.prediction.training import TrainingSettings

    fields = set(TrainingSettings.__dataclass_fields__) - {"seed"}
    for k, s in enumerate(c.settings):
        errors += [(f"settings.{k}.{name}", f"not a training setting (one of {', '.join(sorted(fields))})")
                   for name in s if name not in fields]
    # a held-out rollout starts after a window of history at the coarsest step it may be evaluated at (20 ms)
    history = (max(int(s.get("window", TrainingSettings.window)) for s in c.settings) + 1) * 0.02
    if c.data.duration <= ROLLOUT_SECONDS + history:
        errors.append(("data.duration", f"{c.data.duration:g} s is too short to test a model on: its held-out "
                       f"rollouts are {ROLLOUT_SECONDS:g} s after {history:g} s of history"))
    try:
        _, wind = _wind(WindFile(file=c.data.wind))
    except ValueError as exc:
        errors.append(("data.wind", str(exc)))
    if errors:
        raise CampaignError(errors)
    grid = itertools.product(c.vehicle_types, c.networks, c.settings, c.seeds)
    return [task({"kind": "training", "class": name, "vehicle_type": name, "network": network,
                  "data": c.data.model_dump() | {"disturbances": wind}, "settings": settings, "seed": seed})
            for name, network, settings, seed in grid]


def sampled(tasks: list[Task], sample: Sample | None) -> list[Task]:
    if sample is None or sample.count >= len(tasks):
        return tasks
    chosen = np.sort(np.random.default_rng(sample.seed).choice(len(tasks), sample.count, replace=False))
    return [tasks[i] for i in chosen]


def _where(error: dict) -> tuple[str, str]:
    """(the field's path in the document, the message) of one pydantic error, without the tags of the unions
    (a campaign's kind, a source's key) that pydantic puts into its path."""
    if error["type"] == "kind":
        return "kind", error["msg"]
    loc = [str(x) for x in error["loc"][2:]]
    path = [x for k, x in enumerate(loc) if k + 1 == len(loc) or loc[k + 1] != x]
    return ".".join(path), error["msg"].removeprefix("Value error, ")


def parse_campaign(doc, source: str = "") -> tuple[MissionCampaign | TrainingCampaign, list[Task]]:
    """The campaign and its tasks, in order; raises CampaignError naming each problem's field."""
    if not isinstance(doc, dict):
        raise CampaignError([("", f"expected a mapping of fields, got {type(doc).__name__}")], source)
    try:
        campaign = _Document.model_validate({"campaign": doc}).campaign
    except ValidationError as exc:
        raise CampaignError([_where(e) for e in exc.errors()], source) from exc
    try:
        tasks = _mission_tasks(campaign) if campaign.kind == "missions" else _training_tasks(campaign)
    except CampaignError as exc:
        raise CampaignError(exc.errors, source) from exc
    if len(tasks) > MAX_TASKS:
        raise CampaignError([("", f"{len(tasks)} tasks, more than {MAX_TASKS}: draw a sample (sample.count)")],
                            source)
    return campaign, sampled(tasks, campaign.sample)


def find_campaign(name: str | Path) -> Path:
    """A campaign document by path, or by name (``clutter``) among the packaged ones."""
    path = Path(name)
    packaged = CAMPAIGN_FOLDER / f"{path.name}.yaml"
    if not path.is_file() and path.parent == Path(".") and packaged.is_file():
        return packaged
    return path


def load_campaign(path: str | Path) -> tuple[MissionCampaign | TrainingCampaign, list[Task]]:
    path = find_campaign(path)
    return parse_campaign(read_document(path, CampaignError), str(path))
