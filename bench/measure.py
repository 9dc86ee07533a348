"""Run one command and report its wall time and peak memory as JSON on the last stdout line.

    python bench/measure.py -- rigcal refine scene.h5 -o out

Peak memory is the child's maximum resident set size (getrusage), so it
covers the whole process, imports included.
"""

from __future__ import annotations

import json
import resource
import subprocess
import sys
import time


def main(argv: list[str]) -> int:
    cmd = argv[argv.index("--") + 1 :] if "--" in argv else argv
    began = time.perf_counter()
    proc = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    wall = time.perf_counter() - began
    peak_kib = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    print(json.dumps({"returncode": proc.returncode, "wall_s": wall, "peak_mb": peak_kib / 1024.0, "stderr": proc.stderr[-2000:], "stdout": proc.stdout[-4000:]}))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
