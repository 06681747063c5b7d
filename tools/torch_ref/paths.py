"""Where the torch tools find things, independent of the working directory.

REPO is the repository root (this file is tools/torch_ref/paths.py). DATA is the tests' data folder (the golden
cases under golden/, the official weight names under weights/, hilbert-reference.json), CONFIGS the shipped model
configs: the same files the Rust tests read. BIN is the release binary (`cargo build --release`).
"""
import os
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
DATA = REPO / "tests" / "data"
CONFIGS = REPO / "configs"
BIN = REPO / "target" / "release" / "bevdilation"
