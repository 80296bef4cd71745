"""Entry point under a full Blender: ``blender -b --python evaluation/run.py -- render_configs/<name>.toml``.

Puts the repository root on ``sys.path`` and runs the same CLI as ``python -m evaluation run``.
"""

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from evaluation.cli import main  # noqa: E402

if __name__ == "__main__":
    argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
    if argv and argv[0] != "run" and argv[0] != "check":
        argv = ["run"] + argv
    code = main(argv)
    if code:
        sys.exit(code)
