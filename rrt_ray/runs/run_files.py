"""A finished run's own files, checked against what its checkpoint recorded (a resume and `rrt-ray report`).

    file_sha256    the digest a finished arm records for its buffers/<arm>.npz (in checkpoint/arms.json)
    check_buffers  a finished arm's buffer missing, or not the file it wrote
    check_rows     evaluations.csv holding rows of an arm whose predecessors arms.json does not hold
Each returns lines naming the file; the caller refuses with them before the folder changes.
"""

from __future__ import annotations

import hashlib
from pathlib import Path


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def check_buffers(run_dir: Path, finished: dict, fallback: Path | None = None) -> list[str]:
    """One line for each finished arm whose buffers/<arm>.npz is missing or is not the file its arm wrote;
    `fallback` (the checkpoint's own copies) stands in for a file the run folder lacks."""
    problems = []
    for arm, entry in finished.items():
        want = entry.get("buffer_sha256")
        path = Path(run_dir) / "buffers" / f"{arm}.npz"
        if not path.is_file() and fallback is not None and (Path(fallback) / "buffers" / f"{arm}.npz").is_file():
            path = Path(fallback) / "buffers" / f"{arm}.npz"
        if want is None:
            continue
        if not path.is_file():
            problems.append(f"buffers/{arm}.npz is missing (the {arm} arm finished and wrote it)")
        elif file_sha256(path) != want:
            problems.append(f"buffers/{arm}.npz does not match the sha256 its arm recorded in checkpoint/arms.json "
                            f"(torn or altered, {path.stat().st_size} bytes)")
    return problems


def check_rows(run_dir: Path, arms: list[str], finished: dict) -> list[str]:
    """evaluations.csv holds rows of a later arm while an earlier one is not in arms.json: arms.json lost arms."""
    import csv

    path = Path(run_dir) / "evaluations.csv"
    if not path.is_file():
        return []
    try:
        with open(path, newline="") as fh:
            logged = {row.get("arm") for row in csv.DictReader(fh)}
    except (OSError, csv.Error, UnicodeDecodeError):
        return []  # rewritten from the checkpoint anyway; only a readable one can disagree with it
    later = [i for i, arm in enumerate(arms) if arm in logged]
    missing = [a for a in arms[: max(later)] if a not in finished] if later else []
    if not missing:
        return []
    return [f"evaluations.csv holds rows of {arms[max(later)]}, which runs after {', '.join(missing)}, but "
            f"checkpoint/arms.json does not hold {', '.join(missing)} as finished (deleted or replaced)"]
