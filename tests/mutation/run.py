"""Run the mutation check: each mutant of ``mutants.py`` on a temporary copy of the repository.

    python tests/mutation/run.py                 # every mutant, its target tests
    python tests/mutation/run.py --full          # every mutant, the whole suite (slow)
    python tests/mutation/run.py --only gas-torque-sign kt-table-stale
    python tests/mutation/run.py --check         # only verify that every pattern applies
    python tests/mutation/run.py --write docs/mutation.md

For each mutant: the pristine copy's file gets the one replacement (the pattern must occur
exactly once, else the run stops with the mutant's name: the code moved and the list must
follow), the FMUs are rebuilt if the mutant touches ``fmus/``, the mutant's target tests run
with ``PYTHONPATH`` pointing at the copy (checked: the copy's packages are the ones imported),
and the failing tests are recorded. Before the mutants the same tests (each mutant's targets
with its ``-k``) run on the unmutated copy and must pass, or the table would mean nothing. Not
part of the default test run (it takes minutes); run it before every release. Chosen over
mutmut: mutmut generates thousands of anonymous operator mutants and reruns the suite per
mutant, while the issue asks for a small, named, reviewed list of physically meaningful bugs,
each with the tests meant to catch it, and for FMU rebuilds that mutmut knows nothing about.
"""

from __future__ import annotations

import argparse
import datetime
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from mutants import MUTANTS, Mutant

ROOT = Path(__file__).resolve().parents[2]
FAILED = re.compile(r"^(FAILED|ERROR) (\S+)")


def copy_repository(dest: Path) -> None:
    """Tracked and untracked-but-not-ignored files of the repository (no venv, no build)."""
    listed = subprocess.run(
        ["git", "ls-files", "-co", "--exclude-standard", "-z"],
        cwd=ROOT,
        check=True,
        capture_output=True,
    ).stdout.split(b"\0")
    for raw in listed:
        if not raw:
            continue
        rel = raw.decode()
        src = ROOT / rel
        if src.is_file():
            target = dest / rel
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, target)


def apply(copy: Path, m: Mutant) -> str:
    """Write the mutant into ``copy``; returns the pristine text for restoring."""
    path = copy / m.path
    text = path.read_text()
    count = text.count(m.old)
    if count != 1:
        raise SystemExit(
            f"mutant {m.name}: its pattern occurs {count} times in {m.path} (expected once): "
            "the code changed; update tests/mutation/mutants.py"
        )
    path.write_text(text.replace(m.old, m.new))
    return text


def environment(copy: Path) -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(copy)
    env["XDG_CACHE_HOME"] = str(copy / ".cache")  # an installed crank's FMU cache, per copy
    # Pure FMUs: a mutant's compiled twins would be compiled afresh for every mutant (minutes),
    # and they compute bit for bit what the mutated Python computes (tests/test_native.py).
    env["CRANK_PURE_FMUS"] = "1"
    env.pop("PYTEST_ADDOPTS", None)
    return env


def check_imports(copy: Path) -> None:
    code = "import crank, cranking, estimation, fmus, orchestrator, testcell; print(fmus.__file__)"
    out = subprocess.run(
        [sys.executable, "-c", code],
        cwd=copy,
        env=environment(copy),
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()
    if not Path(out).resolve().is_relative_to(copy.resolve()):
        raise SystemExit(f"the copy's packages are not the ones imported: fmus from {out}")


def build(copy: Path) -> None:
    subprocess.run(
        [sys.executable, "build_fmus.py"],
        cwd=copy,
        env=environment(copy),
        check=True,
        capture_output=True,
    )


def run_tests(copy: Path, targets: tuple[str, ...], keyword: str) -> tuple[int, list[str], float]:
    cmd = [sys.executable, "-m", "pytest", "-q", "-rfE", "-p", "no:cacheprovider", *targets]
    if keyword:
        cmd += ["-k", keyword]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=copy, env=environment(copy), capture_output=True, text=True)
    failed = []
    for line in proc.stdout.splitlines():
        match = FAILED.match(line)
        if match:
            failed.append(match.group(2))
    return proc.returncode, failed, time.perf_counter() - t0


def short(test_id: str) -> str:
    """tests/test_x.py::test_name[param] -> test_x::test_name[param]."""
    return test_id.replace("tests/", "").replace(".py::", "::")


def head_commit() -> str:
    return subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True
    ).stdout.strip()


def table(rows: list[dict], full: bool, commit: str) -> str:
    today = datetime.date.today().isoformat()
    killed = sum(r["killed"] for r in rows)
    scope = "the whole suite" if full else "each mutant's target tests"
    lines = [
        "# Mutation check",
        "",
        f"Run on {today} at commit `{commit}` with `python tests/mutation/run.py"
        f"{' --full' if full else ''}` ({scope} per mutant; the list and its targets are in "
        f"`tests/mutation/mutants.py`).  **{killed} of {len(rows)} mutants killed.**",
        "",
        "A mutant counts as killed when one of its target tests fails; the golden-file "
        "comparison of the bundled campaign is never a target.",
        "",
        "| mutant | class | what | killed | by (first failing tests) | s |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        by = ", ".join(f"`{short(t)}`" for t in r["failed"][:3])
        if len(r["failed"]) > 3:
            by += f" (+{len(r['failed']) - 3})"
        lines.append(
            f"| `{r['name']}` | {r['kind']} | {r['what'].replace('|', chr(92) + '|')} | "
            f"{'yes' if r['killed'] else '**NO**'} | {by} | {r['seconds']:.0f} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="+", metavar="NAME", help="run only these mutants")
    ap.add_argument("--full", action="store_true", help="run the whole suite per mutant")
    ap.add_argument("--check", action="store_true", help="only check that every pattern applies")
    ap.add_argument("--write", type=Path, metavar="FILE", help="also write the table (markdown)")
    args = ap.parse_args(argv)
    chosen = [m for m in MUTANTS if not args.only or m.name in args.only]
    unknown = set(args.only or ()) - {m.name for m in MUTANTS}
    if unknown:
        ap.error(f"unknown mutants: {', '.join(sorted(unknown))}")
    commit = head_commit()  # of the tree copied below (uncommitted changes included)
    with tempfile.TemporaryDirectory(prefix="crank-mutation-") as tmp:
        copy = Path(tmp) / "repo"
        copy_repository(copy)
        for m in chosen:  # every pattern applies before anything runs
            (copy / m.path).write_text(apply(copy, m))
        if args.check:
            print(f"all {len(chosen)} mutant patterns apply once")
            return 0
        check_imports(copy)
        print("building the FMUs of the unmutated copy ...", file=sys.stderr)
        build(copy)
        print("baseline: the targets on the unmutated copy ...", file=sys.stderr)
        # The tests each mutant runs (its targets with its -k), once per distinct set: all of
        # tests/test_errors.py for a mutant that needs two of its cases would take minutes.
        runs = [()] if args.full else sorted({(m.targets, m.keyword) for m in chosen})
        for targets, keyword in runs:
            code, failed, _ = run_tests(copy, targets, keyword)
            if code != 0:
                raise SystemExit(f"baseline fails (exit {code}): {failed[:5]}; fix that first")
        rows = []
        for k, m in enumerate(chosen, 1):
            print(f"[{k}/{len(chosen)}] {m.name} ...", file=sys.stderr, end=" ", flush=True)
            pristine = apply(copy, m)
            try:
                if m.path.startswith("fmus/"):
                    build(copy)
                code, failed, seconds = run_tests(
                    copy, () if args.full else m.targets, "" if args.full else m.keyword
                )
            finally:
                (copy / m.path).write_text(pristine)
            killed = code != 0 and bool(failed)
            print("killed" if killed else f"SURVIVED (exit {code})", file=sys.stderr)
            rows.append(
                {
                    "name": m.name,
                    "kind": m.kind,
                    "what": m.what,
                    "killed": killed,
                    "failed": failed,
                    "seconds": seconds,
                }
            )
    text = table(rows, args.full, commit)
    print(text)
    if args.write:
        args.write.write_text(text)
    return 0 if all(r["killed"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
