"""Parameter sweeps: study specs -> grid points -> batched runs + identification -> Parquet chunks.

A spec (TOML) has sections:
  [study]     name, seed (int), chunk (points per chunk, default 32)
  [base]      a scene (the simulate schema) or `preset = "paper-case-1"` plus overrides
  [grid]      mode = "product" | "zip" | "lhs"; [grid.axes] NAME = axis; lhs: n = samples
              an axis is a list of values, {values = [...]}, {linspace = [lo, hi, n]},
              {logspace = [log10 lo, log10 hi, n]}; for lhs {range = [lo, hi]} or {logrange = [lo, hi]}
              NAME is "section.key" or a short alias (E, c1, c2, poisson, density, depth,
              t_push, t_keep, t_release, dt, method, nodes, dim)
  [identify]  t1, t2, keep_end, keep_fraction, weights (rheobatch.identify.Settings)
  [noise]     replicates (per noise level); force_rel (relative sd), force_abs [N], disp_abs [m],
              sample_every (keep every k-th force sample): each a value or a list, and the
              levels are their product
  [output]    keep_forces (store each point's noise-free total force history)

Every grid point is simulated once; each noise level gets `replicates` noisy copies of its
data (level 0 gets one, noise-free), each identified.  One row per (point, level, replicate).
Chunks are written atomically as DIR/results/chunk-NNNNN.parquet; a rerun skips finished chunks.
"""
from __future__ import annotations

import contextlib
import copy
import hashlib
import itertools
import json
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from . import io
from .batch import simulate_batch
from .errors import InputError, SimulationError
from .identify import PARAMS, Settings, identify
from .scene import from_dict, read_toml, with_preset
from .simulate import resolve_method, simulate

ALIASES = {"E": "material.E", "c1": "material.c1", "c2": "material.c2", "poisson": "material.poisson",
           "gamma": "material.poisson", "density": "material.density", "depth": "protocol.depth",
           "t_push": "protocol.t_push", "t_keep": "protocol.t_keep", "t_release": "protocol.t_release",
           "dt": "integrator.dt", "method": "integrator.method", "nodes": "mesh.nodes", "dim": "mesh.dim",
           "iv_update": "integrator.iv_update", "inertia": "effects.inertia"}
SPEC_SECTIONS = {"study", "base", "grid", "identify", "noise", "output"}
NOISE_KEYS = {"replicates": 0, "force_rel": [0.0], "force_abs": 0.0, "disp_abs": 0.0, "sample_every": 1}
IDENTIFY_KEYS = {"t1", "t2", "keep_end", "keep_fraction", "weights"}


@dataclass(frozen=True)
class Spec:
    name: str
    seed: int
    chunk: int
    base: dict  # resolved scene dict
    points: list  # list of {axis: value} (dotted names)
    identify: dict
    noise: dict
    keep_forces: bool
    raw: dict

    @property
    def digest(self) -> str:
        return hashlib.sha256(json.dumps(self.raw, sort_keys=True, default=str).encode()).hexdigest()[:16]

    @property
    def n_chunks(self) -> int:
        return math.ceil(len(self.points) / self.chunk)


def _axis_values(name, ax):
    if isinstance(ax, list):
        return ax
    if isinstance(ax, dict) and len(ax) == 1:
        (kind, v), = ax.items()
        if kind == "values" and isinstance(v, list):
            return v
        if kind in ("linspace", "logspace") and isinstance(v, list) and len(v) == 3:
            lo, hi, n = v
            if not isinstance(n, int) or n < 1:
                raise InputError(f"grid.axes.{name}", f"{kind} needs [lo, hi, n] with integer n >= 1")
            return (np.linspace if kind == "linspace" else np.logspace)(lo, hi, n).tolist()
    raise InputError(f"grid.axes.{name}", "must be a list, {values = [...]}, {linspace = [lo, hi, n]} "
                     "or {logspace = [lo, hi, n]}")


def _lhs(axes: dict, n: int, seed: int):
    rng = np.random.default_rng(seed)
    cols = {}
    for name, ax in axes.items():
        if not (isinstance(ax, dict) and len(ax) == 1 and next(iter(ax)) in ("range", "logrange")):
            raise InputError(f"grid.axes.{name}", "lhs axes must be {range = [lo, hi]} or {logrange = [lo, hi]}")
        (kind, (lo, hi)), = ax.items()
        u = (rng.permutation(n) + rng.random(n)) / n
        cols[name] = (lo + (hi - lo) * u) if kind == "range" else 10 ** (math.log10(lo) + (math.log10(hi) - math.log10(lo)) * u)
    return [{k: float(cols[k][i]) for k in axes} for i in range(n)]


def _dotted(name: str) -> str:
    full = ALIASES.get(name, name)
    if full.count(".") != 1:
        raise InputError(f"grid.axes.{name}", f"unknown axis (use section.key or one of {', '.join(ALIASES)})")
    return full


def load_spec(path) -> Spec:
    return spec_from_dict(read_toml(path, "study spec"))


def spec_from_dict(raw: dict) -> Spec:
    for k in raw:
        if k not in SPEC_SECTIONS:
            raise InputError(k, f"unknown section (allowed: {', '.join(sorted(SPEC_SECTIONS))})")
    st = raw.get("study", {})
    for k in st:
        if k not in ("name", "seed", "chunk"):
            raise InputError(f"study.{k}", "unknown key (allowed: name, seed, chunk)")
    seed = st.get("seed", 0)
    chunk = st.get("chunk", 32)
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise InputError("study.seed", f"must be an integer >= 0 (got {seed!r})")
    if not isinstance(chunk, int) or isinstance(chunk, bool) or chunk < 1:
        raise InputError("study.chunk", f"must be an integer >= 1 (got {chunk!r})")
    base = with_preset(raw.get("base", {}))
    grid = raw.get("grid", {})
    for k in grid:
        if k not in ("mode", "axes", "n"):
            raise InputError(f"grid.{k}", "unknown key (allowed: mode, axes, n)")
    mode = grid.get("mode", "product")
    axes = grid.get("axes", {})
    if not isinstance(axes, dict):
        raise InputError("grid.axes", "must be a table of axes")
    names = {n: _dotted(n) for n in axes}
    if mode == "product":
        pts = [{}]
        for n, ax in axes.items():
            vals = _axis_values(n, ax)
            pts = [{**p, names[n]: v} for p in pts for v in vals]
    elif mode == "zip":
        cols = {n: _axis_values(n, ax) for n, ax in axes.items()}
        lens = {len(v) for v in cols.values()}
        if len(lens) > 1:
            raise InputError("grid.axes", f"zip needs axes of equal length (got {sorted(lens)})")
        pts = [{names[n]: cols[n][i] for n in cols} for i in range(lens.pop() if lens else 0)] or [{}]
    elif mode == "lhs":
        n = grid.get("n")
        if not isinstance(n, int) or n < 1:
            raise InputError("grid.n", f"lhs needs an integer number of samples n >= 1 (got {n!r})")
        pts = [{names[k]: v for k, v in p.items()} for p in _lhs(axes, n, seed)]
    else:
        raise InputError("grid.mode", f"must be product, zip or lhs (got {mode!r})")
    ident = raw.get("identify", {})
    for k in ident:
        if k not in IDENTIFY_KEYS:
            raise InputError(f"identify.{k}", f"unknown key (allowed: {', '.join(sorted(IDENTIFY_KEYS))})")
    Settings(**ident)  # validates
    noise = dict(NOISE_KEYS)
    for k, v in raw.get("noise", {}).items():
        if k not in NOISE_KEYS:
            raise InputError(f"noise.{k}", f"unknown key (allowed: {', '.join(NOISE_KEYS)})")
        noise[k] = v
    for k in ("force_rel", "force_abs", "disp_abs"):
        vals = noise[k] if isinstance(noise[k], list) else [noise[k]]
        if not vals or any(isinstance(x, bool) or not isinstance(x, (int, float)) or x < 0 for x in vals):
            raise InputError(f"noise.{k}", "must be numbers >= 0 (a number or a list)")
    se = noise["sample_every"] if isinstance(noise["sample_every"], list) else [noise["sample_every"]]
    if not se or any(isinstance(x, bool) or not isinstance(x, int) or x < 1 for x in se):
        raise InputError("noise.sample_every", "must be integers >= 1 (a number or a list)")
    if not isinstance(noise["replicates"], int) or noise["replicates"] < 0:
        raise InputError("noise.replicates", f"must be an integer >= 0 (got {noise['replicates']!r})")
    outp = raw.get("output", {})
    for k in outp:
        if k != "keep_forces":
            raise InputError(f"output.{k}", "unknown key (allowed: keep_forces)")
    return Spec(name=st.get("name", "study"), seed=seed, chunk=chunk, base=base, points=pts, identify=ident,
                noise=noise, keep_forces=bool(outp.get("keep_forces", False)), raw=raw)


# ------------------------------------------------------------------ one chunk
def point_scene_dict(spec: Spec, point: dict) -> dict:
    d = copy.deepcopy(spec.base)
    for k, v in point.items():
        sec, key = k.split(".")
        d.setdefault(sec, {})[key] = v
    return d


def run_id(scene_dict: dict, seed: int) -> str:
    return hashlib.sha256(json.dumps([scene_dict, seed], sort_keys=True, default=str).encode()).hexdigest()[:16]


def _row_seed(spec_seed: int, rid: str, level: int, rep: int) -> int:
    h = hashlib.sha256(f"{spec_seed}:{rid}:{level}:{rep}".encode()).digest()
    return int.from_bytes(h[:8], "little") >> 1


def _batch_key(d: dict) -> str:
    """Everything but the uniform material values: points sharing it run in one batch."""
    k = copy.deepcopy(d)
    for key in ("E", "c1", "c2", "poisson", "density"):
        k["material"].pop(key, None)
    return json.dumps(k, sort_keys=True, default=str)


def _input_columns(d: dict) -> dict:
    m, p = d["material"], d["protocol"]
    return dict(E=m["E"], c1=m["c1"], c2=m["c2"], gamma=m["poisson"], density=m["density"], d=p["depth"],
                tp=p["t_push"], tk=p["t_keep"], tr=p["t_release"], dim=d["mesh"]["dim"],
                nodes="x".join(str(n) for n in (d["mesh"]["nodes"] or [])), dt=d["integrator"]["dt"])


def run_chunk(spec: Spec, k: int) -> pd.DataFrame:
    """Simulate and identify the points of chunk k; one row per (point, noise level, replicate).

    BLAS runs single-threaded here whatever the executor: a LAPACK factorisation's
    summation order depends on its thread count, and rows must not depend on where the
    chunk ran (serial, worker process or dask worker give the same bits)."""
    from threadpoolctl import threadpool_limits
    with threadpool_limits(limits=1):
        return _run_chunk(spec, k)


def _run_chunk(spec: Spec, k: int) -> pd.DataFrame:
    lo, hi = k * spec.chunk, min(len(spec.points), (k + 1) * spec.chunk)
    entries = []  # (index, scene dict, scene or None, error)
    for i in range(lo, hi):
        d = point_scene_dict(spec, spec.points[i])
        try:
            sc = from_dict(d)
            sc, method = resolve_method(sc)
            entries.append([i, sc.to_dict(), sc, method, None])
        except InputError as e:
            entries.append([i, d, None, None, str(e)])
    sims: dict[int, tuple] = {}
    groups: dict[str, list] = {}
    for e in entries:
        if e[2] is None:
            continue
        batchable = e[3] in ("semi-implicit", "quasi-static", "closed-form") and not e[1]["material"]["layers"]
        if batchable:
            groups.setdefault(_batch_key(e[1]), []).append(e)
        else:
            t0 = time.perf_counter()
            try:
                r = simulate(e[2])
                sims[e[0]] = (r.times, r.fy, r.u_final, r.method, time.perf_counter() - t0, None)
            except (SimulationError, InputError) as err:
                sims[e[0]] = (None, None, None, e[3], time.perf_counter() - t0, str(err))
    for members in groups.values():
        sc0 = members[0][2]
        params = [dict(E=m[1]["material"]["E"], c1=m[1]["material"]["c1"], c2=m[1]["material"]["c2"],
                       poisson=m[1]["material"]["poisson"], density=m[1]["material"]["density"]) for m in members]
        try:
            br = simulate_batch(sc0, params, threads=1)
            per = br.wall_time / len(members)
            for j, m in enumerate(members):
                if br.ok[j]:
                    sims[m[0]] = (br.times, br.forces[j][:, :, 1], br.u_final[j], br.method, per, None)
                else:
                    sims[m[0]] = (None, None, None, br.method, per, br.errors[j])
        except (SimulationError, InputError) as err:
            for m in members:
                sims[m[0]] = (None, None, None, m[3], 0.0, str(err))
    rows = []
    st = Settings(**spec.identify)
    levels = noise_levels(spec.noise)
    for i, d, sc, method, err in entries:
        rid = run_id(d, spec.seed)
        base = dict(run_id=rid, point=i, **_input_columns(d),
                    effects=json.dumps(d["effects"], sort_keys=True), integrator=method or "")
        if err is None:
            times, fy, u, method, wall, err = sims[i]
            base["integrator"] = method
            base["wall_time_s"] = wall
        else:
            times = fy = u = None
            base["wall_time_s"] = 0.0
        for li, lv in enumerate(levels):
            rel = lv["force_rel"]
            noisy = lv["force_rel"] > 0 or lv["force_abs"] > 0 or lv["disp_abs"] > 0
            reps = max(1, spec.noise["replicates"]) if noisy else 1
            for rep in range(reps):
                seed = _row_seed(spec.seed, rid, li, rep)
                row = dict(base, noise_force_rel=float(rel), noise_force_abs=float(lv["force_abs"]),
                           noise_disp_abs=float(lv["disp_abs"]), sample_every=int(lv["sample_every"]),
                           replicate=rep, seed=seed, status="failed", error=err or "")
                if err is None:
                    try:
                        row.update(_identify_row(sc, times, fy, u, lv, seed, st, d))
                        row["status"], row["error"] = "ok", ""
                    except InputError as e:
                        row["error"] = f"identify: {e}"
                if spec.keep_forces and err is None and li == 0 and rep == 0:
                    row["t_samples"] = times.tolist()
                    row["fy_total"] = fy.sum(axis=1).tolist()
                rows.append(row)
    return _frame(rows, spec)


def noise_levels(noise: dict) -> list[dict]:
    """The product of the listed force_rel, force_abs, disp_abs and sample_every values."""
    keys = ("force_rel", "force_abs", "disp_abs", "sample_every")
    vals = [noise[k] if isinstance(noise[k], list) else [noise[k]] for k in keys]
    return [dict(zip(keys, combo)) for combo in itertools.product(*vals)]


def _identify_row(sc, times, fy, u, lv, seed, st, d):
    rng = np.random.default_rng(seed)
    k = lv["sample_every"]
    t, f = times[::k], fy[::k]
    if lv["force_rel"] > 0 or lv["force_abs"] > 0:
        f = f * (1 + lv["force_rel"] * rng.standard_normal(f.shape)) + lv["force_abs"] * rng.standard_normal(f.shape)
    if lv["disp_abs"] > 0:
        u = u + lv["disp_abs"] * rng.standard_normal(u.shape)
    pr = sc.protocol
    est = identify(t, f, u, sc.mesh, pr.t_push, pr.t_keep, st)
    truth = dict(E=d["material"]["E"], c1=d["material"]["c1"], c2=d["material"]["c2"], gamma=d["material"]["poisson"])
    out = {}
    for p in PARAMS:
        out[f"{p}_hat"] = est.values[p]
        out[f"{p}_se"] = est.stderr[p]
        out[f"err_{p}"] = (est.values[p] - truth[p]) / truth[p]
    for key in ("alpha", "lambda2", "mu2", "r"):
        out[f"{key}_hat"] = est.values[key]
    dg = est.diagnostics
    out.update(cond_split=dg["cond_split"], rms_push=dg["rms_push"], rms_keep=dg["rms_keep"],
               n_push=dg["n_push"], n_keep=dg["n_keep"], t1=dg["t1"], t2=dg["t2"], keep_end=dg["keep_end"])
    return out


RESULT_FLOATS = [f"{p}_{s}" for p in PARAMS for s in ("hat", "se")] + [f"err_{p}" for p in PARAMS] + \
    ["alpha_hat", "lambda2_hat", "mu2_hat", "r_hat", "cond_split", "rms_push", "rms_keep", "t1", "t2", "keep_end"]


def _frame(rows, spec: Spec) -> pd.DataFrame:
    df = pd.DataFrame(rows)
    for c in RESULT_FLOATS:
        if c not in df:
            df[c] = np.nan
        df[c] = df[c].astype(float)
    for c in ("n_push", "n_keep"):
        if c not in df:
            df[c] = 0
        df[c] = df[c].fillna(0).astype(np.int64)
    df["seed"] = df["seed"].astype(np.int64)
    df["study"] = spec.name
    return df


# ------------------------------------------------------------------ the driver
def chunk_path(out: Path, k: int) -> Path:
    return Path(out) / "results" / f"chunk-{k:05d}.parquet"


def prepare_out(spec: Spec, out: Path, overwrite: bool) -> list[int]:
    """Create or check DIR; return the chunks still to run (resume)."""
    out = Path(out)
    manifest = out / "spec.json"
    if out.exists() and not overwrite:
        if not manifest.exists():
            raise InputError("--out", f"{out} exists and is not a sweep folder; choose a new folder or --overwrite")
        old = json.loads(manifest.read_text())
        if old.get("digest") != spec.digest:
            raise InputError("--out", f"{out} holds a sweep of a different spec; choose a new folder or --overwrite")
    elif out.exists() and overwrite:
        import shutil
        shutil.rmtree(out)
    if not out.exists():
        io.check_out_dir(out, overwrite=False)
        out.mkdir(parents=True)
        (out / "results").mkdir()
        tmp = manifest.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(dict(name=spec.name, digest=spec.digest, n_points=len(spec.points),
                                       chunk=spec.chunk, spec=spec.raw, versions=io.versions()), indent=2, default=str))
        os.replace(tmp, manifest)
    for stale in (out / "results").glob(".chunk-*.tmp"):  # left by a killed run
        stale.unlink()
    return [k for k in range(spec.n_chunks) if not chunk_path(out, k).exists()]


def _write_chunk(out: Path, k: int, df: pd.DataFrame):
    io.write_parquet_atomic(df, chunk_path(out, k))


def run_sweep(spec: Spec, out: Path, workers: int = 1, executor: str = "local", scheduler: str | None = None,
              overwrite: bool = False, progress=None) -> dict:
    """Run every unfinished chunk; results stream to DIR/results as chunks finish."""
    todo = prepare_out(spec, out, overwrite)
    done = spec.n_chunks - len(todo)
    stats = dict(chunks_total=spec.n_chunks, chunks_skipped=done, chunks_run=0, points=len(spec.points))
    t0 = time.perf_counter()
    if progress:
        progress.total = spec.n_chunks
        progress.update(done)

    def counted(k):
        stats["chunks_run"] += 1
        if progress:
            progress.update(1)

    def finished(k, df):
        _write_chunk(out, k, df)
        counted(k)

    if executor == "dask":
        _run_dask(spec, todo, scheduler, workers, finished)
    elif workers <= 1 or len(todo) <= 1:
        for k in todo:
            finished(k, run_chunk(spec, k))
    else:
        _run_local(spec, todo, workers, out, finished, counted)
    stats["wall_time_s"] = time.perf_counter() - t0
    return stats


def _run_local(spec: Spec, todo: list[int], workers: int, out: Path, finished, counted):
    """The calling process is one of the workers: a thread of it runs chunks from the back
    of the queue while workers - 1 spawned processes take them from the front, one at a
    time each, and write their own chunk files (atomically, as the caller does).  A spawned
    worker needs about 1.5 s to import and load the compiled kernels; this way those seconds
    are not lost, and at the end nobody waits for a chunk queued behind another."""
    import threading
    from collections import deque
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    queue = deque(todo)
    lock = threading.Lock()
    local_error: list = []

    def take(front: bool):
        with lock:
            return (queue.popleft() if front else queue.pop()) if queue else None

    def local():
        try:
            while (k := take(front=False)) is not None:
                df = run_chunk(spec, k)
                with lock:
                    finished(k, df)
        except BaseException as e:  # re-raised in the calling thread
            local_error.append(e)

    with _single_threaded_children(), ProcessPoolExecutor(
            max_workers=workers - 1, mp_context=_start_method()) as ex:
        futs: dict = {}
        for _ in range(workers - 1):
            if (k := take(front=True)) is not None:
                futs[ex.submit(_run_and_write, spec, k, out)] = k
        th = threading.Thread(target=local, name="rheobatch-local-chunks")
        th.start()
        try:
            while futs:
                done, _ = wait(futs, return_when=FIRST_COMPLETED)
                for f in done:
                    k = futs.pop(f)
                    f.result()
                    with lock:
                        counted(k)
                    if not local_error and (nk := take(front=True)) is not None:
                        futs[ex.submit(_run_and_write, spec, nk, out)] = nk
        finally:
            if local_error or futs:
                with lock:
                    queue.clear()
            th.join()
    if local_error:
        raise local_error[0]


def _start_method():
    """fork where it is safe, spawn otherwise.  A forked worker starts in milliseconds with
    the kernels loaded; a spawned one needs about 1.5 s (imports, numba's first cache
    load), which is a sixth of a 1,000-point sweep.  Forking is safe on Linux as long as no
    thread pool that the child would use exists yet: BLAS re-initialises after a fork, the
    workers run numba single-threaded (its parallel pool must not have started here), and
    the chunk threads of this module start only after the workers are forked."""
    import multiprocessing as mp
    import sys
    try:
        import numba.np.ufunc.parallel as nbp
        pool_started = bool(getattr(nbp, "_is_initialized", True))
    except ImportError:  # pragma: no cover
        pool_started = True
    if sys.platform == "linux" and not pool_started:
        return mp.get_context("fork")
    return mp.get_context("spawn")


def _run_and_write(spec: Spec, k: int, out: Path) -> int:
    _write_chunk(out, k, run_chunk(spec, k))
    return k


THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS")


@contextlib.contextmanager
def _single_threaded_children():
    """Workers are the parallelism: each must use one thread for BLAS and numba, or two
    workers on two cores oversubscribe them (measured: 2 workers slower than 1).  Spawned
    children read these variables at import, so they are set around the pool's start."""
    old = {k: os.environ.get(k) for k in THREAD_VARS}
    os.environ.update({k: "1" for k in THREAD_VARS})
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _run_dask(spec, todo, scheduler, workers, finished):
    try:
        from dask.distributed import Client, LocalCluster, as_completed
    except ImportError:
        raise InputError("--executor", "dask needs the optional extra: pip install 'rheobatch[dask]'") from None
    cluster = None
    if scheduler:
        client = Client(scheduler)
    else:
        cluster = LocalCluster(n_workers=max(1, workers), threads_per_worker=1, processes=True,
                               dashboard_address=None)
        client = Client(cluster)
    try:
        futs = [client.submit(run_chunk, spec, k, key=f"chunk-{spec.digest}-{k}", pure=False) for k in todo]
        keyed = {f.key: k for f, k in zip(futs, todo)}
        for f in as_completed(futs):
            finished(keyed[f.key], f.result())
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def read_results(out: Path) -> pd.DataFrame:
    return pd.read_parquet(Path(out) / "results")
