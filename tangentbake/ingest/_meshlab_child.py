"""The child process that reads one file with pymeshlab (run as a script by ``load.py``).

MeshLab's importers run native code that can crash the process (a damaged 3DS with a face
count past its data is a SIGSEGV), loop forever, or print on standard output. So they run here,
in a process of their own: ``python _meshlab_child.py FILE TIMEOUT PARENT_PID``. The result is
a pickle written to the file descriptor that was standard output when the process started;
before pymeshlab is imported that descriptor is moved aside and standard output is pointed at
standard error, which the parent captures and never forwards.

The pickle is ``("ok", [(label, vertices, faces, wedge_uv or None, vertex_uv or None), ...])``
or ``("error", exception class name, first line of its message)``. Only the standard library,
numpy and pymeshlab are imported: this file runs as a script, outside the package.
"""

import os
import pickle
import signal
import sys


def _die_with_parent(parent: int) -> None:
    """Linux: get SIGKILL when the parent dies (a batch worker stopped for its time-out)."""
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass
    if os.getppid() != parent:
        os._exit(1)


def _limit_output() -> None:
    """A reader that prints forever must not fill the disk the parent captures stderr on."""
    try:
        import resource

        limit = 16 << 20
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    except (ImportError, ValueError, OSError):
        pass


def main() -> None:
    path, timeout, parent = sys.argv[1], float(sys.argv[2]), int(sys.argv[3])
    result = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)
    sys.stdout = sys.stderr
    _die_with_parent(parent)
    _limit_output()
    if hasattr(signal, "alarm"):
        signal.alarm(int(timeout) + 5)  # a backstop: the parent stops us at `timeout`

    import numpy as np
    import pymeshlab

    meshset = pymeshlab.MeshSet()
    try:
        meshset.load_new_mesh(path)
    except Exception as error:  # MeshLab raises PyMeshLabException with multi-line text
        lines = str(error).strip().splitlines()
        payload = ("error", type(error).__name__, lines[0][:160] if lines else "")
    else:
        meshes = []
        for layer in range(meshset.mesh_number()):
            mesh = meshset.mesh(layer)
            faces = np.asarray(mesh.face_matrix(), dtype=np.int64)
            wedge = vertex_uv = None
            if len(faces) and mesh.has_wedge_tex_coord():
                wedge = np.asarray(mesh.wedge_tex_coord_matrix(), dtype=np.float64).reshape(-1, 2)
            elif len(faces) and mesh.has_vertex_tex_coord():
                vertex_uv = np.asarray(mesh.vertex_tex_coord_matrix(), dtype=np.float64)
            label = getattr(mesh, "label", None)
            name = label() if callable(label) else None
            meshes.append((name or None, np.asarray(mesh.vertex_matrix(), dtype=np.float64), faces, wedge, vertex_uv))
        payload = ("ok", meshes)
    pickle.dump(payload, result, protocol=pickle.HIGHEST_PROTOCOL)
    result.close()


if __name__ == "__main__":
    sys.path.pop(0)  # this folder: nothing here may shadow numpy's or pymeshlab's imports
    main()
