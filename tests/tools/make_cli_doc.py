"""Write docs/cli.md (every option of every command) from the click commands.

    python tests/tools/make_cli_doc.py

tests/cli_table.py renders it; tests/test_cli_docs.py checks the file is current.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from cli_table import DOC, render  # noqa: E402

if __name__ == "__main__":
    DOC.write_text(render(), encoding="utf-8")
    print(f"wrote {DOC.relative_to(DOC.parent.parent)}")
