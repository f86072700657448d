"""``scmil`` console command: a thin dispatcher to the modules that own each subcommand.

Each subcommand lives in its own module exposing ``main(argv: list[str]) -> int``; modules are
imported only when their command runs, so ``scmil --help`` stays fast and one broken optional
part does not break the others.
"""

from __future__ import annotations

import importlib
import sys

# command words -> (module, help). Two-word commands are keyed by both words.
COMMANDS: dict[tuple[str, ...], tuple[str, str]] = {
    ("build",): ("fmus.build", "build the FMUs into fmus/build/"),
    ("simulate",): ("harness.simulate", "run an open-loop system with input profiles from a CSV"),
    ("run",): ("harness.run", "run scenario files (closed loop) and write results"),
    ("report",): ("reports.report", "write the V&V report (HTML, JUnit XML, JSON) of results"),
    ("validate",): ("harness.validate", "run the toolchain validation and write its report"),
    ("regress",): ("reports.regress", "compare results with the baselines (tube tolerances)"),
    ("baseline", "update"): ("reports.baseline", "rewrite the regression baselines from results"),
    ("bench", "cosim"): ("harness.bench_cosim", "master overhead against a bare FMPy loop"),
    ("bench", "mpc"): ("harness.bench_mpc", "benchmark the generated MPC solve time"),
    ("bench", "scenarios"): ("harness.bench_scenarios", "wall time and real-time factor"),
}


def _usage() -> str:
    lines = ["usage: scmil COMMAND [options]", "", "commands:"]
    for words, (_, text) in COMMANDS.items():
        lines.append(f"  {' '.join(words):<18} {text}")
    lines.append("")
    lines.append("Run 'scmil COMMAND --help' for the options of one command.")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(_usage())
        return 0
    for n in (2, 1):
        key = tuple(argv[:n])
        if key in COMMANDS:
            module = importlib.import_module(COMMANDS[key][0])
            return int(module.main(argv[n:]) or 0)
    print(f"scmil: unknown command {' '.join(argv[:2])!r}\n\n{_usage()}", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
