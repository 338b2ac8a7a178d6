"""Docs that the code produces stay in step with it: README examples run, the parameter
table of docs/interfaces.md is the schema's."""

import pathlib
import re

from redlink.config import parameters_markdown

ROOT = pathlib.Path(__file__).resolve().parents[2]


def test_readme_python_examples_run():
    blocks = re.findall(r"```python\n(.*?)```", (ROOT / "README.md").read_text(), re.S)
    assert len(blocks) >= 2
    for block in blocks:
        exec(compile(block, "README.md", "exec"), {})


def test_readme_starts_with_the_two_commands():
    text = (ROOT / "README.md").read_text()
    first_block = re.search(r"```bash\n(.*?)```", text, re.S).group(1).strip().splitlines()
    assert first_block[0].startswith("bash scripts/quickstart.sh")
    assert first_block[1].startswith("bash scripts/test.sh")
    assert "scripts/test.sh" in (ROOT / ".ci" / "run").read_text()


def test_interfaces_doc_has_the_schema_table():
    doc = (ROOT / "docs" / "interfaces.md").read_text()
    assert parameters_markdown() in doc, "regenerate with: python -m redlink.config"
