"""Check that the locked install (requirements/*.txt) was made from today's inputs.

The lock records a fingerprint of what it was resolved from
(``requirements/inputs.sha256``): the dependency tables of ``pyproject.toml``,
the ``requirements/*.in`` files and ``scripts/lock.sh`` itself. When any of
them changed without ``bash scripts/lock.sh`` being run, this exits 1 and says
which input moved and which command refreshes the lock. Standard library only,
so that it runs before anything is installed.

    python3 scripts/check_lock.py            check (scripts/setup.sh runs it)
    python3 scripts/check_lock.py --write    record the fingerprint (lock.sh)
    python3 scripts/check_lock.py --root DIR check another checkout
"""

from __future__ import annotations

import argparse
import hashlib
import json
import re
import sys
import tomllib
from pathlib import Path

REFRESH = "bash scripts/lock.sh"
FINGERPRINT = Path("requirements/inputs.sha256")
LOCKS = ("requirements/product.txt", "requirements/dev.txt", "requirements/gcs.txt")
_PIN = re.compile(r"^([A-Za-z0-9][A-Za-z0-9._-]*)==([^\s\\;]+)")


def _digest(payload: object) -> str:
    text = json.dumps(payload, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def inputs(root: Path) -> dict[str, str]:
    """Each input the lock depends on, named, with its sha256."""
    pyproject = tomllib.loads((root / "pyproject.toml").read_text(encoding="utf-8"))
    project = pyproject.get("project", {})
    found = {
        "pyproject.toml [build-system] requires": _digest(
            pyproject.get("build-system", {}).get("requires", [])
        ),
        "pyproject.toml [project] requires-python": _digest(project.get("requires-python")),
        "pyproject.toml [project] dependencies": _digest(project.get("dependencies", [])),
        "pyproject.toml [project] optional-dependencies": _digest(
            project.get("optional-dependencies", {})
        ),
        "scripts/lock.sh": hashlib.sha256((root / "scripts/lock.sh").read_bytes()).hexdigest(),
    }
    for path in sorted((root / "requirements").glob("*.in")):
        found[f"requirements/{path.name}"] = hashlib.sha256(path.read_bytes()).hexdigest()
    return found


def recorded(root: Path) -> dict[str, str]:
    """The fingerprint written by the last ``lock.sh``; empty if there is none."""
    path = root / FINGERPRINT
    if not path.is_file():
        return {}
    out: dict[str, str] = {}
    for line in path.read_text(encoding="utf-8").splitlines():
        if line.strip() and not line.startswith("#"):
            digest, _, name = line.partition("  ")
            out[name] = digest
    return out


def _normalise(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def pinned(lock: Path) -> dict[str, str]:
    """``name -> version`` of every pin in a lock file (names normalised)."""
    pins: dict[str, str] = {}
    for line in lock.read_text(encoding="utf-8").splitlines():
        match = _PIN.match(line)
        if match:
            pins[_normalise(match.group(1))] = match.group(2)
    return pins


def _requirement_name(spec: str) -> str:
    match = re.match(r"\s*([A-Za-z0-9][A-Za-z0-9._-]*)", spec)
    if match is None:
        raise ValueError(f"unreadable requirement {spec!r}")
    return _normalise(match.group(1))


def problems(root: Path) -> list[str]:
    """Why the lock does not match its inputs; empty when it does."""
    missing = [name for name in LOCKS if not (root / name).is_file()]
    if missing:
        return [f"{', '.join(missing)} missing"]
    found, before = inputs(root), recorded(root)
    if not before:
        return [f"{FINGERPRINT} missing"]
    out = [
        f"{name} changed since the lock was made"
        for name in found
        if found[name] != before.get(name)
    ]
    out += [f"{name} was an input and is gone" for name in before if name not in found]
    # A direct dependency the resolver never saw would be missing from the lock:
    # caught by the fingerprint already, named here to make the message plain.
    pyproject = tomllib.loads((root / "pyproject.toml").read_text(encoding="utf-8"))
    project = pyproject.get("project", {})
    wanted = list(project.get("dependencies", []))
    for extra in project.get("optional-dependencies", {}).values():
        wanted += extra
    dev = pinned(root / "requirements/dev.txt")
    out += [
        f"{spec!r} (pyproject.toml) is not in requirements/dev.txt"
        for spec in wanted
        if _requirement_name(spec) not in dev
    ]
    return out


def write(root: Path) -> None:
    lines = ["# sha256 of each input of the lock; written by scripts/lock.sh, read by"]
    lines.append("# scripts/check_lock.py. Do not edit: run bash scripts/lock.sh.")
    lines += [f"{digest}  {name}" for name, digest in inputs(root).items()]
    (root / FINGERPRINT).write_text("\n".join(lines) + "\n", encoding="utf-8")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--root", type=Path, default=Path(__file__).resolve().parent.parent)
    parser.add_argument("--write", action="store_true", help="record the inputs' fingerprint")
    args = parser.parse_args(argv)
    if args.write:
        write(args.root)
        return 0
    found = problems(args.root)
    if found:
        for problem in found:
            print(f"check_lock: {problem}", file=sys.stderr)
        print(
            f"check_lock: the locked install is out of date: refresh it with `{REFRESH}` "
            "and commit requirements/",
            file=sys.stderr,
        )
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
