"""The NamedTuples of arrays the kernels take (numba types them by their fields), so a kernel
signature names a handful of structures instead of thirty positional arrays, and a new
material model or solver changes what a structure holds, not every signature.

Geometry  conn (ne, nen) int64, grads (ne, nen, dim) [1/m], vol (ne,) [m^3]
Model     coef (n_seg, n_region, n_branch, 2, N_COEF) step coefficients per segment (rows as
          models.COEF_NAMES; mode 0 = lambda, 1 = mu); region (ne,) int64; slot (n_region,
          n_branch) int64 internal-variable slot of each branch, -1 for none
Steps     per segment: n_steps, dt [s], rec, rec_off, cont (bool), free_id, omega [rad/s];
          free sets: free_ptr (n_free_sets + 1,), free (concatenated DOF ids);
          vc, gc0 (n_seg, ndof): prescribed velocity [m/s] and position at the segment start [m]
State     u, v (ndof,) [m, m/s]; thD (ne, n_slot), epD (ne, n_slot, ns) dashpot strains
Record    dofs (n_rec,) recorded DOFs; t_out (nt,) [s]; f_out (nt, n_rec) [N]; u_out (n_u, ndof) [m]
          holds the displacements of the records whose u_row (nt,) is >= 0 (all of them, or
          only the phase ends, which every run keeps for the inversion check)
ModalBasis, ModalSteps, ModalState, ModalRecord: the modal loop's (kernels.modal), here so
          that its numpy twin (solvers.modal_numpy) needs no numba; A1..ETA (models.exact) index
          their per-branch coefficient rows
"""
from collections import namedtuple

Geometry = namedtuple("Geometry", ["conn", "grads", "vol"])
Model = namedtuple("Model", ["coef", "region", "slot"])
Steps = namedtuple("Steps", ["n_steps", "dt", "rec", "rec_off", "cont", "free_id", "omega", "free_ptr", "free",
                             "vc", "gc0"])
State = namedtuple("State", ["u", "v", "thD", "epD"])
Record = namedtuple("Record", ["dofs", "t_out", "f_out", "u_out", "u_row"])

ModalBasis = namedtuple("ModalBasis", ["lam", "BTt"])
ModalSteps = namedtuple("ModalSteps", ["n_steps", "dt", "rec", "rec_off", "cont", "omega", "c", "vcT", "gcT"])
ModalState = namedtuple("ModalState", ["q", "p", "om", "uT", "vT", "wT"])
ModalRecord = namedtuple("ModalRecord", ["t_out", "sig", "sigT", "q_out", "uT_out"])
