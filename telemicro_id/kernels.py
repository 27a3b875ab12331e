"""Compiled per-sample derivative kernels of a model's discrete step, cached on disk.

The output-error NLP of :mod:`telemicro_id.estimation` has one constraint block per sample,
``xs[k+1] = G(xs[k], u[k], theta)`` with ``G`` the model's RODAS3 step
(:meth:`telemicro_id.models.Model.step`) in scaled states ``xs = x / d`` and log-parameters
``theta = log p``.  Its Jacobian and the Hessian of its Lagrangian are block-sparse: each
sample couples only its own states with the parameters.  Rather than let CasADi
differentiate the whole mapped graph (measured: ~0.5 s per Hessian on 11 000 samples in the
virtual machine, and ~100 s of gcc to JIT it), we differentiate one step symbolically --
``G``, ``[dG/dxs, (dG/dtheta)']`` and the Hessian of ``lam' G`` -- compile these three small
functions to C once per (model, Ts, abs_eps, n_sub), and map them over the samples.  The
estimation assembles the sparse NLP derivatives from the mapped blocks.

Compiled libraries are cached in ``$TELEMICRO_CACHE`` (default ``~/.cache/telemicro``) under
the hash of their C source, so a second run with the same model and sample time loads in
milliseconds.  Without a C compiler the same functions run in CasADi's virtual machine.
"""
from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import casadi as ca
import numpy as np

from telemicro_contract.parameters import SlaveStructure

from .models import Model, biased_model, master_model, slave_model

__all__ = ["StepKernels", "step_kernels", "compiled_chunk", "cache_dir"]


def cache_dir() -> Path:
    """Where compiled kernels live: ``$TELEMICRO_CACHE`` or ``~/.cache/telemicro``."""
    return Path(os.environ.get("TELEMICRO_CACHE", Path.home() / ".cache" / "telemicro"))


@dataclass(frozen=True)
class StepKernels:
    """The per-sample functions of one discrete step (all evaluated on a single sample).

    ``G(xs, u, theta, d) -> xs_next``;
    ``J(xs, u, theta, d) -> (xs_next, dG/dxs, (dG/dtheta)')`` -- the parameter block transposed
    (n_theta x nx), so that mapped over the samples it is the defects' parameter Jacobian transposed, the
    column of sample k's state i at ``nx*k + i`` (:func:`telemicro_id.shooting._parameter_jacobian`);
    ``H(xs, u, theta, d, lam) -> (Hxx, Hxtheta, Hthetatheta)`` of ``lam' G``.

    Attributes
    ----------
    model : Model
        The model stepped.
    Ts : float
        Sample time [s].
    abs_eps : float
        Smoothing of |q2'| [m/s].
    G, J, H : casadi.Function
        The step, its Jacobians and the Hessian blocks (above).
    compiled : bool
        Whether they run as compiled C.
    """

    model: Model
    Ts: float
    abs_eps: float
    G: ca.Function
    J: ca.Function
    H: ca.Function
    compiled: bool
    _maps: dict = field(default_factory=dict, init=False, compare=False, hash=False, repr=False)

    def mapped(self, which: str, n: int, shared: bool = False) -> ca.Function:
        """``which`` ("G", "J" or "H") mapped serially over ``n`` samples, built once per
        ``(which, n, shared)`` (measured: ~9 ms per map built, and a fit builds the same decimated NLP
        size up to five times, and scores and screens the same records up to a dozen times).

        Parameters
        ----------
        which : {"G", "J", "H"}
            The kernel.
        n : int
            Number of samples.
        shared : bool, optional
            Take theta and d (inputs 2 and 3) once for all samples instead of one column per sample
            (the identifiability's sensitivities, evaluated straight into numpy).
        """
        key = (which, int(n), bool(shared))
        if key not in self._maps:
            f = getattr(self, which)
            self._maps[key] = f.map(f"m{which}", "serial", int(n), [2, 3], []) if shared else f.map(int(n))
        return self._maps[key]

    def simulate(self, x0, U, theta, d) -> np.ndarray:
        """Scaled states ``xs_0 .. xs_{N-1}`` (nx x N) stepped by ``G`` itself from ``x0``: ``xs[k+1] =
        G(xs[k], U[:, k], theta, d)``, the NLP's constraint, so its defects vanish on them (the same compiled
        step, the same inputs).  ``U`` is nu x N (its last column unused).  In pieces of
        :data:`telemicro_id.models.SIM_CHUNK` steps, one mapaccum built per kernel (as
        :meth:`telemicro_id.models.Model.simulate`: building one over a whole record costs ~3.5 us per step).
        Measured on 300 000 samples of the slave at load 16: 0.43 s CPU, against 0.53 s for the model's
        simulation and 0.60 s more for the defects' check that simulation needed.

        Parameters
        ----------
        x0 : array_like
            Initial scaled state (nx).
        U : numpy.ndarray
            Inputs, nu x N.
        theta : array_like
            Log-parameters (n_theta), as the NLP's.
        d : array_like
            State scales (nx): the physical state is ``d * xs``.
        """
        from .models import SIM_CHUNK, accumulate_in_chunks

        key = ("acc", SIM_CHUNK)
        if key not in self._maps:
            self._maps[key] = self.G.mapaccum("acc", SIM_CHUNK, [0], [0])
        U = np.asarray(U, float)
        X = np.empty((self.nx, U.shape[1]))
        X[:, 0] = np.asarray(x0, float).ravel()
        TH = np.tile(np.asarray(theta, float).reshape(-1, 1), SIM_CHUNK)  # mapped per step: one column each
        D = np.tile(np.asarray(d, float).reshape(-1, 1), SIM_CHUNK)
        X[:, 1:] = accumulate_in_chunks(self._maps[key], X[:, 0], U[:, :-1], TH, D)
        return X

    @property
    def nx(self) -> int:
        return self.model.nx

    @property
    def ntheta(self) -> int:
        return len(self.model.parameters)


def _symbolic(model: Model, Ts: float, n_sub: int, signs: tuple = ()):
    F = model.step(Ts, n_sub)
    nx, nth = model.nx, len(model.parameters)
    xs = ca.SX.sym("xs", nx)
    u = ca.SX.sym("u", model.nu)
    th = ca.SX.sym("theta", nth)
    d = ca.SX.sym("d", nx)
    lam = ca.SX.sym("lam", nx)
    p = ca.exp(th)
    if any(sg < 0 for sg in signs):  # a signed coefficient (K_quad) below zero: p = -exp(theta)
        p = ca.DM(list(signs)) * p
    G = F(d * xs, u, p) / d
    Jx, Jt = ca.jacobian(G, xs), ca.jacobian(G, th)
    H = ca.hessian(ca.dot(lam, G), ca.vertcat(xs, th))[0]
    tag = f"{model.name}"
    fG = ca.Function(f"{tag}_kG", [xs, u, th, d], [G])
    fJ = ca.Function(f"{tag}_kJ", [xs, u, th, d], [G, Jx, Jt.T])
    fH = ca.Function(f"{tag}_kH", [xs, u, th, d, lam], [H[:nx, :nx], H[:nx, nx:], H[nx:, nx:]])
    return fG, fJ, fH


def _compile(functions, key: str) -> Path | None:
    cc = shutil.which(os.environ.get("CC", "gcc")) or shutil.which("cc")
    if cc is None:
        return None
    with tempfile.TemporaryDirectory() as tmp:
        cg = ca.CodeGenerator("kernels.c", {"with_header": False})
        for f in functions:
            cg.add(f)
        cg.generate(tmp + os.sep)
        src = Path(tmp, "kernels.c").read_text()
        digest = hashlib.sha256((src + key).encode()).hexdigest()[:20]
        lib = cache_dir() / f"kernels_{digest}.so"
        if lib.is_file():
            return lib
        lib.parent.mkdir(parents=True, exist_ok=True)
        part = lib.with_name(lib.name + f".{os.getpid()}.part")
        res = subprocess.run([cc, "-O1", "-fPIC", "-shared", str(Path(tmp, "kernels.c")), "-o", str(part)],
                             capture_output=True, text=True)
        if res.returncode != 0:  # pragma: no cover - compiler broken: fall back to the VM
            part.unlink(missing_ok=True)
            return None
        part.replace(lib)  # atomic: a concurrent run sees the old state or the whole library
        return lib


@lru_cache(maxsize=32)
def step_kernels(model_name: str, Ts: float, abs_eps: float = 0.0, n_sub: int = 1,
                 compile: bool = True, bias: bool = False, structure: SlaveStructure | None = None,
                 signs: tuple = ()) -> StepKernels:
    """Kernels of ``model_name``'s step over ``Ts`` (slave: with smooth |q2dot| of ``abs_eps``).

    Parameters
    ----------
    model_name : {"master", "slave"}
    Ts : float
        Sample time [s] (the step integrates one sample with the input held).
    abs_eps : float
        Smoothing of |q2dot| for the slave (:func:`telemicro_id.models.slave_model`).
    n_sub : int
        RODAS3 sub-steps per sample.
    compile : bool
        Compile to C (cached); ``False`` evaluates in CasADi's virtual machine.
    bias : bool
        The model with a constant actuator bias as its last state
        (:func:`telemicro_id.models.biased_model`).
    structure : SlaveStructure, optional
        The slave's family member (default the paper's).
    signs : tuple of float, optional
        Per parameter +1 or -1: the kernels take ``theta = log|p|`` and a signed coefficient
        (``K_quad``) below zero is ``-exp(theta)`` (:meth:`telemicro_id.parameters.ParameterSet.signs`).
    """
    eps = float(abs_eps) if model_name == "slave" else 0.0
    if bias:
        model = biased_model(model_name, eps, structure if model_name == "slave" else None)
    else:
        model = master_model() if model_name == "master" else slave_model(eps, structure)
    fG, fJ, fH = _symbolic(model, float(Ts), int(n_sub), tuple(signs))
    key = f"{model.name}|{Ts!r}|{abs_eps!r}|{n_sub}" + ("" if structure is None or structure.is_paper else
                                                        f"|{structure}|{tuple(signs)}")
    lib = _compile((fG, fJ, fH), key) if compile else None
    if lib is not None:
        fG, fJ, fH = (ca.external(f.name(), str(lib)) for f in (fG, fJ, fH))
    return StepKernels(model, float(Ts), float(abs_eps), fG, fJ, fH, lib is not None)


def compiled_chunk(model: Model, Ts: float, n_sub: int = 1) -> ca.Function:
    """:data:`telemicro_id.models.SIM_CHUNK` steps of ``model`` (its simulation piece, the
    mapaccum of :meth:`telemicro_id.models.Model.step`) as compiled C, cached on disk like the
    kernels and on the model; the virtual machine's piece when no C compiler is found.

    Measured (a 4-element member, 2 048 steps): 14 ms against 37 ms in the virtual machine, the
    same states to the last bit; one compile ~1 s.

    Parameters
    ----------
    model : Model
        The model simulated.
    Ts : float
        Sample time [s].
    n_sub : int, optional
        Sub-steps per sample.
    """
    from .models import SIM_CHUNK

    key = ("compiled chunk", float(Ts), int(n_sub))
    if key not in model._cache:
        f = model._chunk(SIM_CHUNK, Ts, n_sub)
        lib = _compile((f,), f"chunk|{model.name}|{Ts!r}|{n_sub}")
        model._cache[key] = f if lib is None else ca.external(f.name(), str(lib))
    return model._cache[key]
