"""`run` an experiment (resumable; results, table and chart rewritten after every cell), `report` one,
`compare` two of its rows, `pool` two rows over several suites' results files, or regenerate a README's
`readme` blocks from results files."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from lerobot_awm.experiments.chart import chart
from lerobot_awm.experiments.comparison import across_suites, against, comparison, pooled
from lerobot_awm.experiments.readme import readme_section
from lerobot_awm.experiments.report import markdown
from lerobot_awm.experiments.runner import ExperimentRunner
from lerobot_awm.experiments.spec import load_experiment
from lerobot_awm.utils.files import write_text_atomically


def write_report(results: dict, results_path: Path) -> None:
    write_text_atomically(results_path.with_suffix(".md"), markdown(results))
    if results["cells"]:
        chart(results, results_path.with_suffix(".png"))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m lerobot_awm.experiments", description=__doc__)
    commands = parser.add_subparsers(dest="command", required=True)
    run = commands.add_parser("run", help="run every missing cell of an experiment")
    run.add_argument(
        "experiment", type=Path, help="experiment file (JSON), e.g. benchmarks/experiments/x.json"
    )
    run.add_argument(
        "--results-dir",
        type=Path,
        default=Path("benchmarks/results"),
        help="where <name>.json, .md and .png go (commit them)",
    )
    run.add_argument(
        "--work-dir",
        type=Path,
        default=Path("outputs/experiments"),
        help="datasets, checkpoints and logs (never committed)",
    )
    run.add_argument(
        "--rows",
        default=None,
        help="comma-separated row names: run only their missing cells, in this order within each seed "
        "(to spend a limited time on the rows that matter first; the table shows the rest as incomplete)",
    )
    run.add_argument(
        "--dataset",
        action="append",
        default=None,
        metavar="SUITE_SPEC",
        help="run only the datasets of this suite spec (repeatable; e.g. metaworld:button-press-topdown)",
    )
    rediagnose = commands.add_parser(
        "rediagnose", help="diagnose finished cells again from their checkpoints (scores added since)"
    )
    rediagnose.add_argument("experiment", type=Path)
    rediagnose.add_argument("--results-dir", type=Path, default=Path("benchmarks/results"))
    rediagnose.add_argument("--work-dir", type=Path, default=Path("outputs/experiments"))
    rediagnose.add_argument("--rows", default=None, help="comma-separated row names (default: every row)")
    report = commands.add_parser("report", help="rewrite the table and chart of a results file")
    report.add_argument("results", type=Path)
    compare = commands.add_parser(
        "compare", help="paired difference and per-task successes of two rows of a results file"
    )
    compare.add_argument("results", type=Path)
    compare.add_argument("first", help="row name")
    compare.add_argument("second", help="row name it is compared against, on the same seeds and scenes")
    compare.add_argument(
        "--pool",
        type=Path,
        action="append",
        default=[],
        metavar="RESULTS",
        help="another results file of the same protocol on other training seeds, pooled with the first "
        "(repeatable)",
    )
    compare.add_argument(
        "--against",
        type=Path,
        default=None,
        metavar="RESULTS",
        help="read the second row from this results file: the same protocol and seeds on a dataset "
        "recorded from the same scenes in another way (DART noise, or at another commit)",
    )
    pool = commands.add_parser(
        "pool", help="one paired difference of two rows pooled over several suites' results files"
    )
    pool.add_argument("first", help="row name")
    pool.add_argument("second", help="row name it is compared against")
    pool.add_argument(
        "sources",
        nargs="+",
        metavar="RESULTS[+OTHER...]",
        help="a results file holding both rows, or RESULTS+OTHER: the second row read from OTHER, the same "
        "protocol and seeds on the same scenes (as compare --against); RESULTS+OTHER+MORE reads it from "
        "OTHER and MORE pooled over their disjoint training seeds (as compare --pool)",
    )
    pool.add_argument("--out", type=Path, default=None, help="also write the text to this file")
    readme = commands.add_parser("readme", help="regenerate a README's results blocks from results files")
    readme.add_argument("document", type=Path, help="e.g. README.md, with <!-- results: NAME --> blocks")
    readme.add_argument("results", type=Path, nargs="+")
    args = parser.parse_args(argv)

    if args.command in ("run", "rediagnose"):
        experiment = load_experiment(args.experiment)
        results_path = args.results_dir / f"{experiment.name}.json"
        runner = ExperimentRunner(
            experiment,
            results_path,
            args.work_dir / experiment.name,
            on_save=lambda results: write_report(results, results_path),
        )
        rows = args.rows.split(",") if args.rows else None
        if args.command == "run":
            runner.run(rows, args.dataset)
        else:
            print(f"{runner.rediagnose(rows)} cells diagnosed again")
        write_report(runner.results, results_path)
        print(results_path.with_suffix(".md").read_text())
    elif args.command == "compare":
        results = pooled([json.loads(path.read_text()) for path in (args.results, *args.pool)])
        second = args.second
        if args.against is not None:
            results, second = against(results, json.loads(args.against.read_text()), second)
        print(comparison(results, args.first, second))
    elif args.command == "pool":
        sources = []
        for source in args.sources:
            path, *others = source.split("+")
            results, second = json.loads(Path(path).read_text()), args.second
            if others:
                other = pooled([json.loads(Path(p).read_text()) for p in others])
                results, second = against(results, other, second)
            sources.append((results, second))
        text = across_suites(sources, args.first)
        print(text)
        if args.out is not None:
            write_text_atomically(args.out, text + "\n")
    elif args.command == "readme":
        document = args.document.read_text()
        for path in args.results:
            document = readme_section(document, json.loads(path.read_text()), str(path))
        write_text_atomically(args.document, document)
    else:
        write_report(json.loads(args.results.read_text()), args.results)
        print(args.results.with_suffix(".md").read_text())


if __name__ == "__main__":
    main()
