"""Make examples/gel-disc/gel-disc.csv: a synthetic Bose ElectroForce WinTest export of a
compression-relaxation test of a 10 mm x 1 mm gel disc, with a known truth.

The truth is a standard linear solid (an equilibrium spring and one Maxwell branch, Poisson
ratio 0.45) of a quarter disc meshed at resolution 8; its force is the rheobatch closed form of
that specimen along the plate's path, at the record's own sample times.  The record has every
fault a real one has: a preamble, grams-force, compression negative in the file, a
load-cell offset and drift, a second of readings before contact with a meniscus dip, clock
jitter, 100 Hz, and noise on both channels.  No third-party data.

    python examples/gel-disc/make_record.py
"""
import json
from pathlib import Path

from rheobatch.records import synthetic as syn

HERE = Path(__file__).resolve().parent
TRUTH = {"b0.E": 2000.0, "b1.E": 3000.0, "b1.c": 15000.0, "gamma": 0.45}  # Pa, Pa, Pa*s, -
SPECIMEN = {"mesh": {"shape": "cylinder", "diameter": 0.010, "height": 0.001, "resolution": 8,
                     "symmetry": "quarter"},
            "material": {"poisson": TRUTH["gamma"], "branches": [
                {"kind": "spring", "E": TRUTH["b0.E"]},
                {"kind": "maxwell", "E": TRUTH["b1.E"], "c": TRUTH["b1.c"]}]}}
TEST = dict(rate=100.0, t_pre=1.0, depth=0.05e-3, t_ramp=2.0, t_hold=60.0,  # 5 % strain in 2 s, held 60 s
            noise_F=5e-4, noise_d=5e-8,  # N, m: 0.25 % of the peak force; 50 nm on the actuator
            offset=-2.0e-3, drift=3e-6,  # N, N/s: the load cell's zero and its drift
            dip=1.5e-3, jitter=0.05, seed=2026)


def main():
    s = syn.with_model_force(syn.make(**TEST), SPECIMEN)
    files = syn.write_bose(HERE / "gel-disc.csv", s, force_unit="g", compression=-1, advance=-1, preamble=True)
    (HERE / "truth.json").write_text(json.dumps({"values": TRUTH, "test": TEST, "specimen": SPECIMEN,
                                                 "peak_force_N": float(s.F.max())}, indent=2))
    print(f"wrote {files[0].name}: {len(s.t)} samples, peak force {1e3 * s.F.max():.4g} mN; truth.json")


if __name__ == "__main__":
    main()
