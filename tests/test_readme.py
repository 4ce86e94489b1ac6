"""The README's client example, run as written against a real stack (only the address and
prefix changed), so the documented API stays the real one."""

from __future__ import annotations

import contextlib
import io
import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"


def python_blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)


@pytest.mark.slow(5)
def test_the_readme_client_example_runs(stack_factory):
    (example,) = [b for b in python_blocks() if "Client(" in b]
    st = stack_factory(workers=2, prefix="dexlab/v1")
    code = example.replace('connect="tcp/127.0.0.1:7447"', f'connect="{st.endpoint}"')
    assert code != example
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(code, str(README), "exec"), {})
    *events, command, listed, error = out.getvalue().splitlines()
    assert len(events) > 10 and events[-1].startswith("done")  # a progress event a result
    assert len(eval(command)) == 6  # the learned 6-number virtual-finger command
    assert listed.startswith("[Primitive(") and "kind='es'" in listed
    assert error == "invalid hand_config"  # the server's Error, typed, naming the field
