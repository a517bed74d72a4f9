"""A sweep folder's chunks: DIR/results/chunk-NNNNN.parquet, each written atomically (its temp
file starts with a dot and is never read), and the table of every finished chunk."""
from __future__ import annotations

from pathlib import Path

import pandas as pd


def chunk_path(out: Path, k: int) -> Path:
    return Path(out) / "results" / f"chunk-{k:05d}.parquet"


def write_chunk(out: Path, k: int, df: pd.DataFrame) -> None:
    from .. import io
    io.write_parquet_atomic(df, chunk_path(out, k), kind="sweep-chunk")


def read_results(out: Path) -> pd.DataFrame:
    """Every finished chunk of the sweep in `out` as one table (relative errors err_* as fractions)."""
    return pd.read_parquet(Path(out) / "results")
