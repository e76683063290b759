"""Shared fixtures: the repository's folders, the CLI binary, a session-wide suites cache."""

from __future__ import annotations

import os
import pathlib
import shutil

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]


def cli_binary() -> pathlib.Path | None:
    """The `clothcorr` binary of the release build: $CLOTHCORR_BIN, else
    $CARGO_TARGET_DIR/release/clothcorr, else target/release/clothcorr."""
    candidates = []
    if os.environ.get("CLOTHCORR_BIN"):
        candidates.append(pathlib.Path(os.environ["CLOTHCORR_BIN"]))
    if os.environ.get("CARGO_TARGET_DIR"):
        candidates.append(pathlib.Path(os.environ["CARGO_TARGET_DIR"]) / "release" / "clothcorr")
    candidates.append(ROOT / "target" / "release" / "clothcorr")
    found = shutil.which("clothcorr")
    if found:
        candidates.append(pathlib.Path(found))
    return next((c for c in candidates if c.is_file()), None)


@pytest.fixture(scope="session")
def cli() -> pathlib.Path:
    path = cli_binary()
    if path is None:
        pytest.skip("no clothcorr binary: build it with `cargo build --release` or set CLOTHCORR_BIN")
    return path


@pytest.fixture(scope="session")
def models() -> pathlib.Path:
    return ROOT / "models"


@pytest.fixture(scope="session")
def suites(tmp_path_factory) -> pathlib.Path:
    """A suites folder of this session (suites are generated into it on first use)."""
    return tmp_path_factory.mktemp("suites")
