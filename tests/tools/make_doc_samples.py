"""Write the sample outputs into README.md and docs/ from fresh runs of the tool.

    python tests/tools/make_doc_samples.py            # every sample
    python tests/tools/make_doc_samples.py bake-json  # only these

A sample is the fenced block right after a ``<!-- sample: NAME -->`` line; tests/doc_samples.py
says how each is made, and tests/test_doc_examples.py checks the pages against a fresh run.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from doc_examples import blocks, documents, make_example_folder  # noqa: E402
from doc_samples import SAMPLES, generate  # noqa: E402


def main(names: list[str]) -> int:
    wanted = set(names or SAMPLES)
    unknown = wanted - set(SAMPLES)
    if unknown:
        print(f"unknown samples: {sorted(unknown)}; known: {sorted(SAMPLES)}", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory() as tmp:
        folder = make_example_folder(Path(tmp) / "examples")
        for path in documents():
            lines = path.read_text(encoding="utf-8").splitlines(keepends=True)
            changed = False
            for block in reversed(blocks(path)):  # from the end, so line numbers stay right
                if block.sample not in wanted:
                    continue
                body_start = block.line  # index of the first line after the opening fence
                body_end = body_start + block.text.count("\n") - (1 if block.text == "\n" else 0)
                lines[body_start:body_end] = [generate(block.sample, folder)]
                changed = True
                print(f"{path.name}: {block.sample}")
            if changed:
                path.write_text("".join(lines), encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
