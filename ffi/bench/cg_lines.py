"""Self instruction counts per source line from a callgrind output file (everything in the
kernel is inlined into the harness's main, so functions say little; lines do), summed over
the named line ranges of a source file.

    python ffi/bench/cg_lines.py callgrind.out.N ffi/rasterize_cpu.cc [name:first-last ...]
"""
import collections
import os
import re
import sys


def line_costs(path):
    costs = collections.Counter()
    names = {}  # callgrind compresses names: "(id) name" defines, "(id)" refers
    cur_file = None
    skip_next = False
    last_line = 0

    def resolve(v):
        m = re.match(r"\((\d+)\)\s*(.*)", v)
        if not m:
            return v
        if m.group(2):
            names[m.group(1)] = m.group(2)
        return names.get(m.group(1), v)

    for raw in open(path):
        line = raw.rstrip("\n")
        if line.startswith(("fl=", "fi=", "fe=")):
            cur_file = resolve(line[3:])
            continue
        if line.startswith(("cfl=", "cfi=", "cfn=", "fn=")):
            if line.startswith(("cfl=", "cfi=")):
                resolve(line[4:])
            elif line.startswith("cfn="):
                resolve(line[4:])
            else:
                resolve(line[3:])
            continue
        if line.startswith("calls="):
            skip_next = True
            continue
        m = re.match(r"^([+-]?\d+|\*)\s+(\d+)", line)
        if not m:
            continue
        pos = m.group(1)
        if pos == "*":
            ln = last_line
        elif pos[0] in "+-":
            ln = last_line + int(pos)
        else:
            ln = int(pos)
        last_line = ln
        if skip_next:
            skip_next = False
            continue
        costs[(cur_file, ln)] += int(m.group(2))
    return costs


def main():
    path, src = sys.argv[1], sys.argv[2]
    costs = line_costs(path)
    total = sum(costs.values())
    base = os.path.basename(src)
    in_src = {ln: c for (f, ln), c in costs.items() if f and os.path.basename(f) == base}
    print(f"total {total:,}  in {base}: {sum(in_src.values()):,}")
    for spec in sys.argv[3:]:
        name, rng = spec.split(":")
        a, b = (int(x) for x in rng.split("-"))
        s = sum(c for ln, c in in_src.items() if a <= ln <= b)
        print(f"  {name:<20} {s:>15,}")
    if len(sys.argv) == 3:
        for ln in sorted(in_src):
            if in_src[ln] > total / 500:
                print(f"  {ln:5d} {in_src[ln]:>15,}")


if __name__ == "__main__":
    main()
