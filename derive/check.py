"""``python -m derive.check MODEL.toml --against generated``: fail with a diff if the committed files are stale."""

from __future__ import annotations

import argparse
import difflib
import filecmp
import subprocess
import sys
import tempfile
from pathlib import Path

from derive.urdf import load_source

__all__ = ["compare_trees", "main"]


def compare_trees(expected: Path, actual: Path, *, max_lines: int = 80) -> list[str]:
    """Differences between a fresh derivation ``expected`` and the committed ``actual``, as text lines."""
    out: list[str] = []
    exp_files = {p.relative_to(expected) for p in expected.rglob("*") if p.is_file()}
    act_files = {p.relative_to(actual) for p in actual.rglob("*") if p.is_file()} if actual.exists() else set()
    for rel in sorted(exp_files - act_files):
        out.append(f"missing in {actual}: {rel}")
    for rel in sorted(act_files - exp_files):
        out.append(f"not produced by derive (stale file): {actual / rel}")
    for rel in sorted(exp_files & act_files):
        a, b = expected / rel, actual / rel
        if filecmp.cmp(a, b, shallow=False):
            continue
        try:
            diff = difflib.unified_diff(
                b.read_text().splitlines(), a.read_text().splitlines(), f"{actual / rel} (committed)", f"{rel} (fresh)", lineterm=""
            )
            lines = list(diff)
        except UnicodeDecodeError:
            lines = [f"binary file differs: {rel}"]
        out.append(f"differs: {actual / rel}")
        out += lines[:max_lines] + ([f"... ({len(lines) - max_lines} more diff lines)"] if len(lines) > max_lines else [])
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m derive.check", description="Regenerate into a temporary directory and compare with the committed generated/.")
    p.add_argument("model", help="model TOML file")
    p.add_argument("--against", default="generated", help="output root holding <model name>/ (default: generated)")
    args = p.parse_args(argv)
    name = load_source(args.model)[0].name
    with tempfile.TemporaryDirectory() as tmp:
        subprocess.run([sys.executable, "-m", "derive", args.model, "--out", tmp, "--quiet"], check=True)
        problems = compare_trees(Path(tmp) / name, Path(args.against) / name)
    if problems:
        print("\n".join(problems))
        print(f"\n{args.against}/{name} is stale: run `make derive` and commit the result.", file=sys.stderr)
        return 1
    print(f"{args.against}/{name} is up to date.")
    return 0


if __name__ == "__main__":
    sys.exit(main())
