"""Stage the small files of every complete case of one or more study folders for git.

Study folders are ignored (their checkpoints and snapshots are large); a complete case's
record (case.toml, run.json, summary.json, force_displacement.csv / .png) is small and is
what a later session resumes past and what the validation tables are made from.

    python validation/keep_cases.py validation/predict-twins-study validation/jacket-twins-study
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

KEEP = ("case.toml", "run.json", "summary.json", "force_displacement.csv", "force_displacement.png")


def complete_cases(study: Path) -> list[Path]:
    """The case folders of a study whose run.json says complete."""
    cases = []
    for record in sorted(study.glob("cases/*/run.json")):
        try:
            status = json.loads(record.read_text()).get("status")
        except (OSError, json.JSONDecodeError):
            continue
        if status == "complete":
            cases.append(record.parent)
    return cases


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("studies", nargs="+", type=Path, help="study folders (bonesph study --out)")
    parser.add_argument("--dry-run", action="store_true", help="list the files, stage nothing")
    args = parser.parse_args(argv)
    files = []
    for study in args.studies:
        if not (study / "cases").is_dir():
            print(f"{study}: no cases/ folder (is it a study folder made by bonesph study --out?)",
                  file=sys.stderr)
            return 2
        found = complete_cases(study)
        print(f"{study}: {len(found)} complete case(s)")
        files += [str(case / name) for case in found for name in KEEP if (case / name).is_file()]
    if files and not args.dry_run:
        subprocess.run(["git", "add", "-f", "--", *files], check=True)
    print(f"{len(files)} file(s) {'would be ' if args.dry_run else ''}staged")
    return 0


if __name__ == "__main__":
    sys.exit(main())
