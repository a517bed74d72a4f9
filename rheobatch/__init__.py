"""rheobatch: FE simulation and physical-parameter identification of rheological bodies.

The public API (every name below is imported on first use, so `import rheobatch` and the
command line's help stay instant):

  scenes     load(path), from_dict(d), preset(name), Scene
  running    simulate(scene) -> SimResult; prepare(scene) -> RunPlan; run(plan, materials) -> BatchResult;
             simulate_batch(scene, params)
  materials  Material, RegionMaterial, Branch
  meshes     Mesh, box3d, rect2d, read_mesh(path)
  identify   estimate(scene, result) -> Estimate (the paper's closed form); Settings
  fit        fit(scene, Measurements, FitOptions) -> FitResult (model updating); Measurements.from_result(result)
             (Data: the deprecated name of Measurements)
  sweeps     load_spec(path), spec_from_dict(d), run_sweep(spec, out), read_results(out), summarize(out)
All quantities are SI: Pa, Pa*s, m, s, N, kg/m^3.
"""
__version__ = "0.2.0"

_EXPORTS = {
    "load": "scene", "from_dict": "scene", "preset": "scene", "Scene": "scene",
    "simulate": "simulate", "prepare": "plan", "RunPlan": "plan", "run": "runner", "simulate_batch": "batch",
    "SimResult": "result", "BatchResult": "result",
    "Material": "models", "RegionMaterial": "models", "Branch": "models",
    "Mesh": "mesh", "box3d": "mesh", "rect2d": "mesh", "read_mesh": "mesh.read",
    "InputError": "errors", "SimulationError": "errors", "EstimateError": "errors", "NotIdentifiable": "errors",
    "ImplausibleEstimate": "errors",
    "estimate": "identify", "Estimate": "identify", "Settings": "identify",
    "fit": "updating", "Measurements": "data", "FitOptions": "updating", "FitResult": "updating",
    "load_spec": "sweep", "spec_from_dict": "sweep", "run_sweep": "sweep", "read_results": "sweep", "Spec": "sweep",
    "summarize": "summary",
}
__all__ = sorted(_EXPORTS)
_DEPRECATED = {"Data": "data"}  # old names, resolved (with a DeprecationWarning) but not exported

# the submodule rheobatch.simulate shares the function's name: import it (it is light) and bind
# the name to the function, so a later `import rheobatch.simulate` does not shadow it
from . import simulate as _simulate_module  # noqa: E402

simulate = _simulate_module.simulate


def __getattr__(name):
    import importlib
    if name in _DEPRECATED:
        return getattr(importlib.import_module(f".{_DEPRECATED[name]}", __name__), name)
    if name in _EXPORTS:
        value = getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
        globals()[name] = value
        return value
    try:  # a submodule (rheobatch.scene, rheobatch.models, ...) on first use
        return importlib.import_module(f".{name}", __name__)
    except ModuleNotFoundError as e:
        if e.name != f"{__name__}.{name}":
            raise
    raise AttributeError(f"module 'rheobatch' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(__all__))
