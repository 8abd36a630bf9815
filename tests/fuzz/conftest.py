import sys
from pathlib import Path

# the fuzz modules import each other and the suite's helpers by name
HERE = Path(__file__).resolve().parent
for folder in (HERE, HERE.parent):
    if str(folder) not in sys.path:
        sys.path.insert(0, str(folder))
