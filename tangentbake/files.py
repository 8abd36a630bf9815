"""Small file-system facts every writer needs, in one place."""

from __future__ import annotations

import os


def umask() -> int:
    """The process umask. Read from /proc where it is there (setting and restoring it, the only
    portable way, races with threads that create files meanwhile)."""
    try:
        with open("/proc/self/status", encoding="ascii", errors="replace") as status:
            for line in status:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0)
    os.umask(mask)
    return mask


def plain_file_mode() -> int:
    """The mode open() would give a new file: 0666 less the umask. Temporary files (mkstemp,
    NamedTemporaryFile) are created 0600; outputs renamed from them get this mode instead."""
    return 0o666 & ~umask()
