"""The README's Python blocks run as written, in order in one namespace as a reader
would run them: the first on the built-in arm, the rest on the characters their
"data/..." paths name, read from the shared data folder (skipped without it), in a
scratch folder."""

import re
import warnings
from pathlib import Path

import pytest
from conftest import SHARED_DATA

README = Path(__file__).resolve().parent.parent / "README.md"
BLOCKS = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S) if README.is_file() else []


def test_readme_blocks_run(tmp_path, monkeypatch):
    assert BLOCKS and '"data/' not in BLOCKS[0], "the first block must run on a fresh machine"
    monkeypatch.chdir(tmp_path)
    namespace = {}
    for index, code in enumerate(BLOCKS):
        if '"data/' in code:
            if not SHARED_DATA.is_dir():
                pytest.skip(f"{SHARED_DATA} is absent: blocks {index}.. need it")
            code = code.replace('"data/', f'"{SHARED_DATA}/')
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            exec(compile(code, f"README.md python block {index}", "exec"), namespace)
    assert (tmp_path / "soldier.glb").is_file()
