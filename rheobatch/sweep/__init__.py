"""Parameter sweeps: study specs -> grid points -> batched runs + identification -> Parquet chunks.

A spec (TOML) has sections:
  [study]     name, seed (int), chunk (points per chunk, default 32), max_rows (default 1,000,000)
  [base]      a scene (the simulate schema), `scene = "cyl.toml"` (a scene file, relative to the
              spec) or `preset = "paper-case-1"`, plus overrides ([base.material] E = ...)
  [grid]      mode = "product" | "zip" | "lhs"; [grid.axes] NAME = axis; lhs: n = samples
              an axis is a list of values, {values = [...]}, {linspace = [lo, hi, n]},
              {logspace = [log10 lo, log10 hi, n]}; for lhs {range = [lo, hi]} or {logrange = [lo, hi]}
              NAME is "section.key" or a short alias (E, c1, c2, poisson, density, depth,
              t_push, t_keep, t_release, dt, method, nodes, dim); every value must have the
              scene key's type
  [identify]  rheobatch.identify.Settings: t1, t2, keep_end, keep_fraction, weights,
              lag_multiple, lag_max_noise, max_cond, sigma_disp
  [noise]     replicates (per noise level); force_rel (relative sd), force_abs [N], disp_abs [m],
              sample_every (keep every k-th force sample): each a value or a list, and the
              levels are their product
  [output]    keep_forces (store each point's noise-free total force history)

The spec is counted before it is built: more rows (points x levels x replicates) than
max_rows is refused with the estimated work and memory.  Every grid point is simulated
once; each noise level gets `replicates` noisy copies of its data (level 0 gets one,
noise-free), each identified.  One row per (point, level, replicate), with status ok,
failed or implausible.  Chunks are written atomically as DIR/results/chunk-NNNNN.parquet and
recorded (size, sha256) in DIR/manifest.jsonl; a rerun checks them and skips finished
chunks.  DIR/spec.json carries the rheobatch signature and the resolved spec a resume must
match.  One run at a time holds DIR.

The package's parts: spec (the spec, its noise levels and digest), grid (axes -> points), points
(a chunk's point scenes, built from the first with the same other keys),
rows (one chunk's rows), chunks (chunk files, read_results), driver (the output folder,
resume, run_sweep), executors (local worker processes, dask).
"""
from ..columns import ALIASES  # noqa: F401
from .chunks import chunk_path, read_results, trusted_chunks, write_chunk  # noqa: F401
from .driver import Target, prepare_out, run_sweep  # noqa: F401
from .executors import WorkerDied  # noqa: F401
from .rows import (  # noqa: F401
    Entry,
    Outcome,
    _identify_row_status,
    _input_columns,
    point_scene_dict,
    run_chunk,
    run_id,
)
from .spec import (  # noqa: F401
    DEFAULT_MAX_ROWS,
    FIT_KEYS,
    RESULTS_FORMAT,
    Spec,
    check_size,
    load_spec,
    noise_levels,
    rows_per_point,
    spec_from_dict,
    with_spec_folder,
)
