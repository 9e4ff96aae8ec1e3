"""Sum the compile logs written through sitecustomize.py: XLA compile time by program name and by
test, tracing and lowering time by test, persistent-cache hits, and the programs compiled more than
once (the same persistent-cache key missed again, in one process or another), which sharing could
save (see README.md).

    python experiments/suite_compile/analyze.py [LOG_DIR]
"""

from __future__ import annotations

import collections
import re
import sys
from collections.abc import Iterator
from pathlib import Path

COMPILED = re.compile(r"Finished XLA compilation of (\S+) in ([0-9.e-]+) sec")
MISSED = re.compile(r"PERSISTENT COMPILATION CACHE MISS for '(\S+)' with key '(\S+)'")
UNWRITTEN = re.compile(r"Not writing persistent cache entry "
                       r"(?:for '\S+' because it (uses host|took <)|since (process))")
TRACED = re.compile(r"Finished (?:tracing \+ transforming \S+ for pjit|jaxpr to MLIR module conversion \S+) in "
                    r"([0-9.e-]+) sec")


def processes(log_dir: Path) -> Iterator[list[tuple[str, str]]]:
    """Each process's log as (test, JAX's message) lines, in the order it wrote them."""
    for path in sorted(log_dir.glob("*.log")):
        lines = (line.split("\t", 3) for line in path.read_text(errors="replace").splitlines())
        yield [(parts[2].split(" ")[0], parts[3]) for parts in lines if len(parts) == 4]


def read(log_dir: Path) -> tuple[list[tuple[str, str, float]], dict[str, float], int]:
    compiles, traced, hits = [], collections.Counter(), 0
    for process in processes(log_dir):
        for test, message in process:
            if m := COMPILED.match(message):
                compiles.append((test, m.group(1), float(m.group(2))))
            elif m := TRACED.match(message):
                traced[test] += float(m.group(1))
            elif "Persistent compilation cache hit" in message:
                hits += 1
    return compiles, traced, hits


def repeats(log_dir: Path) -> tuple[list[tuple[str, str, float, str]], int]:
    """(test, program, compile seconds, why it was not served) of every compile whose cache key had
    missed before, in any process; and how many distinct keys were compiled. A miss is paired with
    the next compile its process finishes; why: the first compile's reason for not writing its entry
    ("took <": under the minimum compile time, "uses host": a host callback, "process": not
    process 0), or "no reason logged" (its entry may have been written after the other compile began)."""
    first_reason: dict[str, str] = {}
    again = []
    for process in processes(log_dir):
        missed = compiled = None  # the key of the miss awaiting its compile; of the last compile
        for test, message in process:
            if m := MISSED.match(message):
                missed = m.group(2)
            elif (m := COMPILED.match(message)) and missed is not None:
                if missed in first_reason:
                    again.append((test, m.group(1), float(m.group(2)), first_reason[missed]))
                    compiled = None
                else:
                    first_reason[missed] = "no reason logged"
                    compiled = missed
                missed = None
            elif (m := UNWRITTEN.match(message)) and compiled is not None:
                first_reason[compiled] = m.group(1) or m.group(2)
                compiled = None
    return again, len(first_reason)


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
    again, distinct = repeats(log_dir)
    print(f"\n{distinct} distinct cache keys; {len(again)} compiled again, {sum(a[2] for a in again):.0f} s")
    why = collections.Counter()
    for _, _, seconds, reason in again:
        why[reason] += seconds
    print("  by why the first compile's entry was not there: " + ", ".join(f"{r} {s:.0f} s" for r, s in why.items()))
    again_by_test = collections.Counter()
    for test, name, seconds, reason in again:
        again_by_test[(test, name, reason)] += seconds
    for (test, name, reason), seconds in again_by_test.most_common(15):
        print(f"{seconds:9.1f}  {name} ({reason})  {test}")
    by_test = collections.Counter()
    for test, _, seconds in compiles:
        by_test[test] += seconds
    print("\ncompile s  trace s  test")
    for test, seconds in by_test.most_common(30):
        print(f"{seconds:9.1f} {traced[test]:8.1f}  {test}")


if __name__ == "__main__":
    main()
