"""The measuring child shared by the whole-process benchmarks.

MEASURE_CHILD runs one command and prints its wall time and resource usage as JSON. It runs as a
fresh interpreter per measurement: RUSAGE_CHILDREN accumulates over every child a process has
waited for, so reusing one parent would let an earlier, bigger run mask a later peak.
Usage: [sys.executable, "-c", MEASURE_CHILD, STDOUT_FILE, STDERR_FILE, *command].
"""

MEASURE_CHILD = r"""
import json, resource, subprocess, sys, time
out, err = open(sys.argv[1], "wb"), open(sys.argv[2], "wb")
start = time.perf_counter()
code = subprocess.call(sys.argv[3:], stdout=out, stderr=err)
wall = time.perf_counter() - start
usage = resource.getrusage(resource.RUSAGE_CHILDREN)
# ru_maxrss is KiB on Linux and bytes on macOS
scale = 1 if sys.platform == "darwin" else 1024
print(json.dumps({"code": code, "wall_s": wall, "user_s": usage.ru_utime, "sys_s": usage.ru_stime,
                  "max_rss_bytes": usage.ru_maxrss * scale}))
"""
