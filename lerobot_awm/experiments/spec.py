"""What an experiment is: rows (policies with flags), datasets, training seeds, step budgets and scenes.

An experiment is a JSON file (see `benchmarks/experiments/`); every row is trained on the same recorded data
with the same steps, batch and seeds, and evaluated on the same scenes, so that rows can be compared pairwise.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import MISSING, asdict, dataclass, field, fields
from functools import reduce
from pathlib import Path

from lerobot_awm.policy.config_schema import RETIRED_OPTIONS

SCENE_SPLITS = {"test": "eval", "validation": "validation"}  # experiment word -> suites' seed_split
DEVICES = ("cpu", "cuda")
FIRST_SCENE_SEED = (
    1000  # lerobot-eval's default --seed: the test table uses the scenes every user evaluates on
)


@dataclass(frozen=True)
class Row:
    """One policy configuration: a LeRobot policy type and the `--policy.*` (or `--config_path`) flags."""

    name: str
    policy: str
    flags: tuple[str, ...] = ()
    # Inference-time settings (e.g. `--policy.n_action_steps=4`) cost no training: such a row names an earlier
    # row in `trained_as` and evaluates that row's checkpoints with `eval_flags` added to lerobot-eval.
    eval_flags: tuple[str, ...] = ()
    trained_as: str | None = None

    def to_json(self) -> dict:
        """The row as written in results files; fields at their defaults are left out, so that results
        recorded before those fields existed still match their definition."""
        out = {"name": self.name, "policy": self.policy, "flags": list(self.flags)}
        if self.eval_flags:
            out["eval_flags"] = list(self.eval_flags)
        if self.trained_as is not None:
            out["trained_as"] = self.trained_as
        return out


@dataclass(frozen=True)
class Dataset:
    """A recorded dataset of expert episodes: one training run per (row, dataset, seed)."""

    suite_spec: str  # e.g. "metaworld:button-press-topdown" or "metaworld:easy3"
    episodes_per_task: int
    render_size: int = 96
    cameras: str | None = None  # comma-separated cameras recorded and evaluated; None: the suite's first
    # Std of Gaussian noise on the expert's executed actions, each frame labelled with the expert's own action
    # (DART): the data show recoveries from states the noiseless expert never visits. 0: no noise.
    dart_noise: float = 0.0

    def to_json(self) -> dict:
        """The dataset as written in results files; `cameras` and `dart_noise` only when set, so that results
        recorded before the fields existed still match their definition."""
        out = {
            "suite_spec": self.suite_spec,
            "episodes_per_task": self.episodes_per_task,
            "render_size": self.render_size,
        }
        if self.cameras:
            out["cameras"] = self.cameras
        if self.dart_noise:
            out["dart_noise"] = self.dart_noise
        return out

    @property
    def key(self) -> str:
        cameras = f"|{self.cameras}" if self.cameras else ""
        dart = f"|dart{self.dart_noise:g}" if self.dart_noise else ""
        return f"{self.suite_spec}|{self.episodes_per_task}|{self.render_size}px{cameras}{dart}"

    @property
    def title(self) -> str:
        """How tables name it."""
        cameras = f", cameras {self.cameras}" if self.cameras else ""
        dart = f", DART noise {self.dart_noise:g}" if self.dart_noise else ""
        size = f"{self.render_size} px{cameras}{dart}"
        return f"{self.suite_spec}, {self.episodes_per_task} episodes per task, {size}"


@dataclass(frozen=True)
class Experiment:
    name: str
    rows: tuple[Row, ...]
    datasets: tuple[Dataset, ...]
    seeds: tuple[int, ...]
    budgets: tuple[int, ...]  # training steps at which checkpoints are evaluated (one run to the largest)
    batch_size: int = 32
    eval_episodes: int = 50  # scenes per task, the same for every row and seed
    scenes: str = "test"  # "test" (reported results) or "validation" (choosing settings)
    instruction_split: str = "heldout"
    num_workers: int = 2
    device: str = "cpu"  # where lerobot-train and lerobot-eval run the policies: "cpu" or "cuda"
    # Held-out expert episodes per task on which `lerobot_awm.tools.diagnose` scores the world model of every
    # awm_vla checkpoint with alignment, next to its success (0: not scored).
    diagnose_episodes: int = 0
    notes: str = ""
    extra: dict = field(default_factory=dict)

    @property
    def seed_split(self) -> str:
        return SCENE_SPLITS[self.scenes]

    @property
    def save_freq(self) -> int:
        return reduce(math.gcd, self.budgets)

    def to_json(self) -> dict:
        out = json.loads(json.dumps(asdict(self)))  # tuples as lists, as the results file holds them
        out["rows"] = [row.to_json() for row in self.rows]
        out["datasets"] = [dataset.to_json() for dataset in self.datasets]
        return out

    def row(self, name: str) -> Row:
        return next(row for row in self.rows if row.name == name)


def _require(condition: bool, where: str, expected: str, got) -> None:
    if not condition:
        raise ValueError(f"experiment: `{where}` = {got!r}; expected {expected}.")


NAME = re.compile(r"^[A-Za-z0-9_.-]+$")
# Experiment field removed -> the last plugin version that had it. Committed experiment files that still name
# one describe what ran at that version; the encoder pretraining went with the option its runs fed.
RETIRED_FIELDS = {"pretrain_encoder": RETIRED_OPTIONS["encoder_init_path"]}
# Dataset fields removed after validation, with the last commit that recorded them.
RETIRED_DATASET_FIELDS = {"frames_after_success": "commit 46a663f"}


def dataset_from_json(data: dict, where: str, source: str | Path) -> Dataset:
    """A dataset as an experiment or results file writes it; a retired or unknown key is an error that names
    it (`where`, e.g. "datasets[0]", in `source`)."""
    if retired := next((key for key in data if key in RETIRED_DATASET_FIELDS), None):
        raise ValueError(
            f"experiment: `{where}.{retired}` was retired; the last version that had it is "
            f"{RETIRED_DATASET_FIELDS[retired]}; check that commit out to run {source}."
        )
    known = sorted(f.name for f in fields(Dataset))
    unknown = sorted(set(data) - set(known))
    _require(not unknown, where, f"only the keys {known}", unknown)
    return Dataset(**data)


def load_experiment(path: str | Path) -> Experiment:
    """Read and check an experiment file; every error names the field and what was expected."""
    path = Path(path)
    try:
        raw = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as error:
        raise ValueError(f"experiment: cannot read {path}: {error}") from error
    _require(isinstance(raw, dict), "<file>", "a JSON object", type(raw).__name__)
    if retired := next((key for key in raw if key in RETIRED_FIELDS), None):
        version = RETIRED_FIELDS[retired]
        raise ValueError(
            f"experiment: `{retired}` was retired; the last version that had it is {version}; "
            f"check that commit out to run {path}."
        )
    known = {f.name for f in fields(Experiment)}
    required = {f.name for f in fields(Experiment) if f.default is MISSING and f.default_factory is MISSING}
    unknown = sorted(set(raw) - known)
    _require(not unknown, "<keys>", f"only {sorted(known)}", unknown)
    for key in sorted(required):
        _require(key in raw, key, "to be present", None)
    _require(
        isinstance(raw["name"], str) and bool(NAME.match(raw["name"])),
        "name",
        "letters, digits, '_', '-' or '.'",
        raw["name"],
    )

    rows = []
    _require(isinstance(raw["rows"], list) and len(raw["rows"]) >= 1, "rows", "a non-empty list", raw["rows"])
    for i, row in enumerate(raw["rows"]):
        _require(
            isinstance(row, dict)
            and {"name", "policy"} <= set(row)
            and set(row) <= {"name", "policy", "flags", "eval_flags", "trained_as"},
            f"rows[{i}]",
            'an object with "name", "policy" and optional "flags", "eval_flags", "trained_as"',
            row,
        )
        _require(
            bool(NAME.match(str(row["name"]))),
            f"rows[{i}].name",
            "letters, digits, '_', '-' or '.'",
            row["name"],
        )
        for key in ("flags", "eval_flags"):
            flags = row.get(key, [])
            _require(
                isinstance(flags, list) and all(isinstance(f, str) and f.startswith("--") for f in flags),
                f"rows[{i}].{key}",
                'a list of "--name=value" strings',
                flags,
            )
        trained_as = row.get("trained_as")
        if trained_as is not None:
            sources = {earlier.name: earlier for earlier in rows}
            _require(
                trained_as in sources and sources[trained_as].trained_as is None,
                f"rows[{i}].trained_as",
                f"the name of an earlier row that trains its own runs (one of {sorted(sources)})",
                trained_as,
            )
            _require(
                not row.get("flags") and row["policy"] == sources[trained_as].policy,
                f"rows[{i}]",
                f'no "flags" and the policy of row {trained_as!r} (it evaluates that row\'s checkpoints)',
                row,
            )
        rows.append(
            Row(
                row["name"],
                str(row["policy"]),
                tuple(row.get("flags", [])),
                tuple(row.get("eval_flags", [])),
                trained_as,
            )
        )
    names = [row.name for row in rows]
    _require(len(set(names)) == len(names), "rows[].name", "distinct names", names)

    datasets = []
    _require(
        isinstance(raw["datasets"], list) and len(raw["datasets"]) >= 1,
        "datasets",
        "a non-empty list",
        raw["datasets"],
    )
    for i, data in enumerate(raw["datasets"]):
        _require(
            isinstance(data, dict) and "suite_spec" in data and "episodes_per_task" in data,
            f"datasets[{i}]",
            'an object with "suite_spec" and "episodes_per_task"',
            data,
        )
        dataset = dataset_from_json(data, f"datasets[{i}]", path)
        _require(
            isinstance(dataset.episodes_per_task, int) and dataset.episodes_per_task >= 1,
            f"datasets[{i}].episodes_per_task",
            "a positive integer",
            dataset.episodes_per_task,
        )
        _require(
            dataset.cameras is None or (isinstance(dataset.cameras, str) and bool(dataset.cameras)),
            f"datasets[{i}].cameras",
            'comma-separated camera names of the suite, e.g. "front,top"',
            dataset.cameras,
        )
        _require(
            isinstance(dataset.dart_noise, int | float)
            and not isinstance(dataset.dart_noise, bool)
            and 0 <= dataset.dart_noise < float("inf"),
            f"datasets[{i}].dart_noise",
            "a finite std >= 0",
            dataset.dart_noise,
        )
        datasets.append(dataset)

    seeds, budgets = raw["seeds"], raw["budgets"]
    _require(
        isinstance(seeds, list)
        and len(seeds) >= 1
        and all(isinstance(s, int) and s >= 0 for s in seeds)
        and len(set(seeds)) == len(seeds),
        "seeds",
        "distinct non-negative integers",
        seeds,
    )
    _require(
        isinstance(budgets, list)
        and len(budgets) >= 1
        and all(isinstance(b, int) and b >= 1 for b in budgets)
        and budgets == sorted(set(budgets)),
        "budgets",
        "increasing positive integers",
        budgets,
    )
    options = {key: raw[key] for key in known - required if key in raw}
    experiment = Experiment(
        raw["name"], tuple(rows), tuple(datasets), tuple(seeds), tuple(budgets), **options
    )
    _require(experiment.scenes in SCENE_SPLITS, "scenes", f"one of {tuple(SCENE_SPLITS)}", experiment.scenes)
    _require(
        experiment.instruction_split in ("train", "heldout"),
        "instruction_split",
        '"train" or "heldout"',
        experiment.instruction_split,
    )
    for key in ("batch_size", "eval_episodes"):
        value = getattr(experiment, key)
        _require(isinstance(value, int) and value >= 1, key, "a positive integer", value)
    _require(experiment.device in DEVICES, "device", f"one of {DEVICES}", experiment.device)
    value = experiment.diagnose_episodes
    _require(isinstance(value, int) and value >= 0, "diagnose_episodes", "a non-negative integer", value)
    return experiment
