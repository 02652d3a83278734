"""The README's Python example runs as written, against a tiny trained run."""

import re
from pathlib import Path

from ctp.config import preset
from ctp.training.train import train

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_python_example_runs(tmp_path, umaze_dataset, capsys):
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    assert blocks, "README has no python example"
    code = blocks[0]
    assert '"runs/demo/run"' in code
    run = train(preset("tiny", "maze2d-umaze-v1"), umaze_dataset, tmp_path / "run", progress=False)
    exec(compile(code.replace('"runs/demo/run"', repr(str(run))), "README.md", "exec"), {})
    out = capsys.readouterr().out
    assert re.search(r"^return \d+(\.\d+)?$", out.strip(), flags=re.M)
