"""Refuses rows that set a policy option this version does not have, before anything is recorded or trained.

Experiment files outlive options: a committed file may name an option, or a value of one, that was retired
after it ran. LeRobot's CLI would refuse it only when the row's turn comes, possibly hours into a run and with
a draccus traceback; here the row is refused at once, naming the option and, for a retired one, the last
version that had it.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Iterator
from dataclasses import fields
from pathlib import Path

from lerobot.configs.policies import PreTrainedConfig

from lerobot_awm.experiments.spec import Row
from lerobot_awm.policy.config_schema import RETIRED_OPTIONS, RETIRED_VALUES

# Policy type -> (option -> last version, (option, value) -> last version): only the plugin's own policy
# keeps a record of what it retired; other policies' options are checked against their config alone.
RETIRED = {"awm_vla": (RETIRED_OPTIONS, RETIRED_VALUES)}
# Placeholders the runner once filled in a row's flags -> the last commit that filled them.
RETIRED_PLACEHOLDERS = {"{paraphrases_lexicon}": "commit 165cd56"}


def _policy_settings(row: Row) -> Iterator[tuple[str, str, str]]:
    """(how the row sets it, option, value as written on a command line) for every policy option the row
    sets: `--policy.*` flags and eval flags (of a nested `--policy.a.b`, `a`) and the `policy` section of a
    `--config_path` file (read from the working directory, as lerobot-train reads it)."""
    for flag in (*row.flags, *row.eval_flags):
        key, _, value = flag.removeprefix("--").partition("=")
        if key.startswith("policy."):
            name = key.removeprefix("policy.").split(".")[0]
            yield f"--policy.{name}", name, value
    for flag in row.flags:
        key, _, path = flag.removeprefix("--").partition("=")
        if key == "config_path":
            try:
                policy = json.loads(Path(path).read_text()).get("policy", {})
            except (OSError, json.JSONDecodeError) as error:
                raise ValueError(f"row {row.name!r}: cannot read {flag}: {error}") from error
            for name, value in policy.items():
                if name != "type":
                    text = value if isinstance(value, str) else json.dumps(value)
                    yield f"{flag}: policy.{name}", name, text


def option_errors(row: Row) -> list[str]:
    """What is wrong with the policy options of `row`, one message each (none: LeRobot's CLIs accept them)."""
    try:
        known = {f.name for f in fields(PreTrainedConfig.get_choice_class(row.policy))}
    except KeyError:
        return [f"row {row.name!r}: {row.policy!r} is not a LeRobot policy type"]
    retired_options, retired_values = RETIRED.get(row.policy, ({}, {}))
    errors = [
        f"row {row.name!r}: {placeholder} in {flag} was retired; the last version that had it is {version}; "
        "check that commit out to rerun this row"
        for flag in row.flags
        for placeholder, version in RETIRED_PLACEHOLDERS.items()
        if placeholder in flag
    ]
    # A retired option is named as such even while it is still a field (removed from the config later).
    for setting, name, value in _policy_settings(row):
        if name in retired_options:
            retired, version = setting, retired_options[name]
        elif (name, value) in retired_values:
            retired, version = f"{setting}={value}", retired_values[(name, value)]
        elif name not in known:
            errors.append(f"row {row.name!r}: {setting} is not an option of {row.policy}")
            continue
        else:
            continue
        errors.append(
            f"row {row.name!r}: {retired} was retired; the last version that had it is {version}; "
            "check that commit out to rerun this row"
        )
    return errors


def check_options(rows: Iterable[Row]) -> None:
    """Raise one error listing every problem of `rows`, so that a single pass shows all there is to fix."""
    errors = [error for row in rows for error in option_errors(row)]
    if errors:
        raise ValueError("experiment: rows this version cannot run:\n  " + "\n  ".join(errors))
