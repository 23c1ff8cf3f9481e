"""README and notebook blocks regenerated from results files, so that a document's figures are the file's."""

from __future__ import annotations

from lerobot_awm.experiments.report import markdown


def readme_section(document: str, results: dict, results_path: str) -> str:
    """`document` with the block between `<!-- results: NAME -->` and `<!-- /results: NAME -->` replaced by
    the tables of `results` (NAME: the experiment's name), so that a README's figures come from the file."""
    name = results["experiment"]["name"]
    start, end = f"<!-- results: {name} -->", f"<!-- /results: {name} -->"
    if document.count(start) != 1 or document.count(end) != 1 or document.index(start) > document.index(end):
        raise ValueError(f"readme: expected one `{start}` ... `{end}` block, in that order")
    # Without the file's own title; its section headings become minor ones under the README's.
    tables = markdown(results).split("\n", 2)[2].replace("\n## ", "\n#### ")
    origin = f"*Generated from `{results_path}` by `python -m lerobot_awm.experiments readme`.*"
    body = f"{start}\n{origin}\n\n{tables}"
    before, rest = document.split(start, 1)
    return before + body + end + rest.split(end, 1)[1]
