"""The Python API page's example (docs/api.md, linked from README.md) runs as written and prints what
the page says it prints; its table names functions that exist."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

API_PAGE = Path(__file__).resolve().parent.parent / "docs" / "api.md"


def api_page() -> str:
    return API_PAGE.read_text()


def fenced(text: str, language: str) -> list[str]:
    return re.findall(rf"```{language}\n(.*?)```", text, flags=re.S)


@pytest.mark.slow
def test_the_python_api_example_runs_as_written(tmp_path):
    api = api_page()
    (code,), (expected,) = fenced(api, "python"), fenced(api, "text")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600,
                            cwd=tmp_path)   # from elsewhere: the scenarios come with the package
    assert result.returncode == 0, result.stderr
    assert result.stdout == expected
    assert list(tmp_path.iterdir()) == [], "the example wrote files (it runs without a log)"


def test_the_python_api_table_names_what_exists():
    """Every function in the table exists with the parameters the table shows."""
    import importlib
    import inspect
    rows = re.findall(r"^\| `(ciddp\.controller\.[\w.]+)\((.*)\) -> \w+` \|", api_page(), flags=re.M)
    assert len(rows) == 3
    for dotted, params in rows:
        module, name = dotted.rsplit(".", 1)
        function = getattr(importlib.import_module(module), name)
        signature = inspect.signature(function).parameters
        shown = [p.split("=")[0].strip() for p in params.split(",") if p.strip() not in ("*", "")]
        for param in shown:
            assert param in signature, f"{dotted} has no parameter {param!r}"
        required = [n for n, p in signature.items() if p.default is inspect.Parameter.empty]
        assert set(required) <= set(shown), f"{dotted}: docs/api.md leaves out {required}"
    from ciddp.controller.trace import MPC_FIELDS, PLANT_FIELDS
    for field in PLANT_FIELDS + MPC_FIELDS:
        assert f"`{field}[" in api_page(), f"the Trace field {field} is not described"
