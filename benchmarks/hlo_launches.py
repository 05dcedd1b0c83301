"""Kernel launches of a compiled step, counted from its optimised HLO text (issue 5): every
while loop with its trip count, the kernels its body launches per trip (fusions, custom calls,
copies, ...; parameters, constants, tuples and bitcasts launch nothing) and in all, by the
named scope of the loop (physics, ppo_update, estimator_update, ...).

    python benchmarks/hlo_launches.py STEP.hlo.txt[.gz] [--scale-loop N:M ...]

`benchmarks/profile_step.py` saves the step's HLO (DIR/step.hlo.txt.gz). On a GPU a kernel
launch costs microseconds however small the kernel, so a loop of many tiny kernels (PPO's
minibatches of 64 transitions) is launch-bound where the physics, with thousands of worlds per
kernel, is not. --scale-loop 8:128 reads a loop of 8 trips as 128 (the PPO updates of a
256-env step as those of a 4,096-env step, whose HLO differs only in sizes). A custom call is
one launch here; MuJoCo Warp's FFI call launches its own kernels inside it (not in the HLO).
"""

from __future__ import annotations

import argparse
import gzip
import re
import sys

SILENT = {"parameter", "get-tuple-element", "tuple", "constant", "bitcast", "after-all", "partition-id",
          "replica-id", "opt-barrier", "add-dependency"}
"""Instructions that launch no kernel."""

_HEADER = re.compile(r"^(?:ENTRY )?%?([\w.\-]+) .*\{$")
_OPCODE = re.compile(r"\s([a-z][a-z0-9\-]*)\((?:%|\))")


def computations(text: str) -> tuple[dict[str, list[str]], str]:
    """HLO module text -> ({computation: instruction lines}, entry computation)."""
    comps, current, entry = {}, None, None
    for line in text.splitlines():
        if not line.startswith(" "):
            m = _HEADER.match(line)
            if m:
                current = m.group(1)
                comps[current] = []
                entry = current if line.startswith("ENTRY") else entry
            continue
        if current and line.startswith(("  %", "  ROOT %")):
            comps[current].append(line)
    if entry is None:
        raise ValueError("no ENTRY computation: not an HLO module's text")
    return comps, entry


def opcode(line: str) -> str:
    m = _OPCODE.search(line.split(", metadata=")[0])
    return m.group(1) if m else "parameter"  # a parameter's or constant's operand-less form


def _attr(line: str, pattern: str) -> str | None:
    m = re.search(pattern, line)
    return m.group(1) if m else None


def loops(comps: dict[str, list[str]], entry: str, scale: dict[int, int] | None = None) -> list[dict]:
    """Every while loop, depth first: name (its op_name scope), depth, trips, launches per trip
    of its body (nested loops included, plus one for the loop's predicate) and in all over the
    step (a nested loop's total counts every trip of the loops around it)."""
    scale = scale or {}
    found: list[dict] = []

    def launches(comp: str, depth: int, runs: int = 1) -> int:
        """Launches of one run of `comp`; loops inside it are recorded with their totals over
        the `runs` times the step runs `comp`."""
        total = 0
        for line in comps[comp]:
            op = opcode(line)
            if op == "while":
                body, cond = _attr(line, r"body=%([\w.\-]+)"), _attr(line, r"condition=%([\w.\-]+)")
                trips = int(_attr(line, r'"known_trip_count":\{"n":"(\d+)"') or 1)
                trips = scale.get(trips, trips)
                row = {"name": _attr(line, r'op_name="([^"]*)"') or "", "depth": depth, "trips": trips}
                found.append(row)
                per_trip = launches(body, depth + 1, runs * trips) + launches(cond, depth + 1, runs * trips) + 1
                row.update(per_trip=per_trip, total=runs * trips * per_trip)
                total += trips * per_trip
            elif op == "conditional":
                branches = re.findall(r"%([\w.\-]+)", _attr(line, r"branch_computations=\{([^}]*)\}") or "")
                branches += [b for b in (_attr(line, r"true_computation=%([\w.\-]+)"),
                                         _attr(line, r"false_computation=%([\w.\-]+)")) if b]
                total += 1 + max((launches(b, depth + 1, runs) for b in branches), default=0)
            elif op not in SILENT:
                total += 1
        return total

    top = launches(entry, 0)
    return [{"name": "(whole step)", "depth": -1, "trips": 1, "per_trip": top, "total": top}, *found]


def table(rows: list[dict]) -> str:
    lines = ["| loop (named scope) | trips | launches per trip | launches in all |", "|---|---:|---:|---:|"]
    for r in rows:
        name = re.sub(r"^jit\([^)]*\)/", "", re.sub(r"(while/body/)?eval_jaxpr/", "", r["name"]))
        lines.append(f"| {'  ' * max(r['depth'], 0)}{name[-70:]} | {r['trips']:,} | {r['per_trip']:,} | {r['total']:,} |")
    return "\n".join(lines) + "\n"


def _scale(text: str) -> tuple[int, int]:
    try:
        n, m = (int(v) for v in text.split(":"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not N:M (two whole numbers)") from None
    return n, m


def main(argv=None) -> int:
    from mjx_dlo.cli import UsageError, _Parser

    p = _Parser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("hlo")
    p.add_argument("--scale-loop", type=_scale, action="append", default=[],
                   help="read loops of N trips as M trips, e.g. 8:128")
    try:
        args = p.parse_args(argv)
        opener = gzip.open if args.hlo.endswith(".gz") else open
        with opener(args.hlo, "rt") as f:
            comps, entry = computations(f.read())
    except UsageError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except (OSError, EOFError, UnicodeDecodeError, ValueError) as e:
        print(f"error: {args.hlo}: {e}", file=sys.stderr)
        return 2
    print(table(loops(comps, entry, dict(args.scale_loop))), end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
