"""Packaging, the CLI entry point and the Blender-free rule for facemanifold/."""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

import facemanifold
from facemanifold.cli import COMMANDS, build_parser
from facemanifold.errors import FileFormatError
from facemanifold.io.atomic import atomic_open, write_json
from facemanifold.landmarks import IBUG68_INDICES, LANDMARK_NAMES, N_LANDMARKS

ROOT = Path(__file__).resolve().parents[1]
BANNED = {"bpy", "mathutils", "bmesh", "pickle"}


def _imported_modules(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module.split(".")[0])
    return names


def test_core_package_never_imports_blender():
    offenders = {
        str(p.relative_to(ROOT)): sorted(_imported_modules(p) & BANNED)
        for p in (ROOT / "facemanifold").rglob("*.py")
        if _imported_modules(p) & BANNED
    }
    assert offenders == {}


def test_core_import_does_not_load_bpy():
    code = "import sys, facemanifold, facemanifold.cli; sys.exit('bpy' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0


def test_version_and_help():
    out = subprocess.run(
        [sys.executable, "-m", "facemanifold", "--version"], capture_output=True, text=True
    )
    assert out.returncode == 0 and facemanifold.__version__ in out.stdout
    parser = build_parser()
    for name in COMMANDS:  # module names; the subcommand spells "_" as "-"
        with pytest.raises(SystemExit) as exc:
            parser.parse_args([name.replace("_", "-"), "--help"])
        assert exc.value.code == 0


def test_landmark_model_is_the_papers_42_points():
    assert N_LANDMARKS == 42 == len(LANDMARK_NAMES) == len(set(LANDMARK_NAMES))
    assert IBUG68_INDICES == tuple(range(17, 27)) + tuple(range(28, 60))


def test_atomic_write_leaves_target_untouched_on_failure(tmp_path):
    target = tmp_path / "out.json"
    write_json(target, {"a": 1})
    with pytest.raises(RuntimeError):
        with atomic_open(target, "w") as fh:
            fh.write("partial")
            raise RuntimeError("boom")
    assert json.loads(target.read_text()) == {"a": 1}
    assert [p.name for p in tmp_path.iterdir()] == ["out.json"]
    with pytest.raises(ValueError):
        write_json(target, {"x": float("nan")})
    assert json.loads(target.read_text()) == {"a": 1}


def test_groundtruth_loader_rejects_foreign_and_truncated(tmp_path):
    from facemanifold.io.groundtruth import load_groundtruth

    with pytest.raises(FileFormatError, match="not found"):
        load_groundtruth(tmp_path / "missing.json")
    bad = tmp_path / "bad.json"
    bad.write_text('{"format": "facemanifold.groundtruth", "version": 1, "fram')
    with pytest.raises(FileFormatError, match="JSON"):
        load_groundtruth(bad)
    bad.write_text(json.dumps({"format": "something.else"}))
    with pytest.raises(FileFormatError, match="not a facemanifold"):
        load_groundtruth(bad)
    bad.write_text(json.dumps({"format": "facemanifold.groundtruth", "version": 1}))
    with pytest.raises(FileFormatError, match="missing or malformed"):
        load_groundtruth(bad)


def test_atomic_outputs_get_normal_permissions(tmp_path):
    import os

    from facemanifold.io.atomic import atomic_temp_path

    write_json(tmp_path / "a.json", {})
    with atomic_temp_path(tmp_path / "b.bin") as tmp:
        tmp.write_bytes(b"x")
    umask = os.umask(0)
    os.umask(umask)
    for name in ("a.json", "b.bin"):
        assert (tmp_path / name).stat().st_mode & 0o777 == 0o666 & ~umask
