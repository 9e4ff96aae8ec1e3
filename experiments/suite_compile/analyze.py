"""Sum the compile logs written through sitecustomize.py: XLA compile time by program name and by
test, tracing and lowering time by test, persistent-cache hits (see README.md).

    python experiments/suite_compile/analyze.py [LOG_DIR]
"""

from __future__ import annotations

import collections
import re
import sys
from pathlib import Path

COMPILED = re.compile(r"Finished XLA compilation of (\S+) in ([0-9.e-]+) sec")
TRACED = re.compile(r"Finished (?:tracing \+ transforming \S+ for pjit|jaxpr to MLIR module conversion \S+) in "
                    r"([0-9.e-]+) sec")


def read(log_dir: Path) -> tuple[list[tuple[str, str, float]], dict[str, float], int]:
    compiles, traced, hits = [], collections.Counter(), 0
    for path in sorted(log_dir.glob("*.log")):
        for line in path.read_text(errors="replace").splitlines():
            parts = line.split("\t", 3)
            if len(parts) < 4:
                continue
            test, message = parts[2].split(" ")[0], parts[3]
            if m := COMPILED.match(message):
                compiles.append((test, m.group(1), float(m.group(2))))
            elif m := TRACED.match(message):
                traced[test] += float(m.group(1))
            elif "Persistent compilation cache hit" in message:
                hits += 1
    return compiles, traced, hits


def main() -> None:
    log_dir = Path(sys.argv[1] if len(sys.argv) > 1 else "/tmp/suite_compile_logs")
    compiles, traced, hits = read(log_dir)
    print(f"{len(compiles)} XLA compiles, {sum(c[2] for c in compiles):.0f} s; tracing and lowering "
          f"{sum(traced.values()):.0f} s; {hits} persistent-cache hits")
    by_name = collections.defaultdict(list)
    for _, name, seconds in compiles:
        by_name[name].append(seconds)
    print("\ncompile s  count  max s  program")
    for name, times in sorted(by_name.items(), key=lambda kv: -sum(kv[1]))[:20]:
        print(f"{sum(times):9.1f} {len(times):6d} {max(times):6.1f}  {name}")
    by_test = collections.Counter()
    for test, _, seconds in compiles:
        by_test[test] += seconds
    print("\ncompile s  trace s  test")
    for test, seconds in by_test.most_common(30):
        print(f"{seconds:9.1f} {traced[test]:8.1f}  {test}")


if __name__ == "__main__":
    main()
