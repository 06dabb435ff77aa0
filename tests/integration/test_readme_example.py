"""The README's Python client library example runs as printed, against a real server."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from tests.support.live_server import ServerProcess

README = Path(__file__).resolve().parents[2] / "README.md"


def _library_example() -> str:
    text = README.read_text(encoding="utf-8")
    section = text.split("### Python client library", 1)[1]
    match = re.search(r"```python\n(.*?)```", section, re.DOTALL)
    assert match, "README: no python block under 'Python client library'"
    return match.group(1)


@pytest.mark.timeout(60)
async def test_the_readme_client_example_runs(
    dev_server: ServerProcess, capsys: pytest.CaptureFixture[str]
) -> None:
    code = _library_example()
    assert "asyncio.run(main())" in code
    namespace: dict[str, object] = {"__name__": "readme_example"}
    exec(compile(code.replace("asyncio.run(main())", ""), str(README), "exec"), namespace)
    main = namespace["main"]
    await main(dev_server.ws)  # type: ignore[operator]
    out = capsys.readouterr().out.splitlines()
    assert out[-1].startswith("received ")
    numbers = [int(line.split()[0]) for line in out[:-1]]
    assert numbers[-1] == 90
    assert any(line.endswith(" ms") and "n/a" not in line for line in out[:-1])
