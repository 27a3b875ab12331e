"""Records: one logged experiment prepared for the output-error NLP, and its noise level.

A record holds the measured output, the inputs, the estimated measurement noise (from second
differences), the state scaling (each state's range in the data) and the initial guess of
the state trajectory (the simulation at the start parameters).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from scipy.signal import savgol_filter
from scipy.stats import sigmaclip

from .experiments import Experiment, quantum
from .kernels import step_kernels
from .models import master_model, slave_model
from .parameters import ParameterError, ParameterSet

__all__ = ["noise_level", "noise_rms", "sensor_noise", "noise_colour", "NoiseColour", "decimate", "decimation_factor", "default_abs_eps", "velocity",
           "smoothing_window", "inputs", "auto_offset", "starts_at_rest", "Record", "state_guess", "make_record",
           "delayed"]

#: A record starts at rest when its input stays within REST_INPUT of its largest |input| and its
#: output within REST_OUTPUT noise levels of one value over a lead-in of at least REST_LEAD_IN
#: seconds (and REST_LEAD_SAMPLES samples) -- e.g. the 5 ms before the P-loop step of section 3.4.1.
REST_INPUT = 1e-3
REST_OUTPUT = 5.0
REST_LEAD_IN = 1e-3
REST_LEAD_SAMPLES = 10


def noise_level(y: np.ndarray) -> float:
    """Measurement noise [unit of y, rms] from second differences: rms(diff2(y))/sqrt(6).

    Exact for white noise on a signal that is smooth at the sample rate; an upper bound
    otherwise (the signal's own curvature adds, and a step's edge: on the convergence study's
    0.2 s steps with 2 nm noise it reads 1.94-6.64 nm, where :func:`sensor_noise` reads
    1.92-2.17 nm).  The fit's weights and start decisions keep this estimate: with
    :func:`sensor_noise` in its place the study's loop + step column fell from 12/12 to 10/12
    (docs/identification.md, "The noise of a step record: the sensor's, for the poor-fit test").
    On noise a low-pass in the sensor chain coloured, second differences see only its high-frequency
    tail (1/6.3 of a 1 kHz-filtered noise's rms at 10 kHz; :func:`noise_rms` reads it from the
    spectrum), and the weights keep that too: with the spectrum's rms in them the light rig's 1 Hz loop
    + 0.2 s step, 1 kHz low-pass, ran over 20 min instead of 132 s, the step 40x heavier against the
    loop carrying the filter's lag as a model error (docs/identification.md, "A filtered sensor").

    Parameters
    ----------
    y : numpy.ndarray
        The measured output [its unit: m or rad].

    Returns
    -------
    float
        The noise's rms [unit of y], at least 1e-9 of its range.
    """
    y = np.asarray(y, float)
    s = float(np.sqrt(np.mean(np.diff(y, 2) ** 2) / 6.0)) if len(y) > 2 else 0.0
    return max(s, 1e-9 * float(np.ptp(y)), 1e-300)


def noise_rms(y: np.ndarray) -> float:
    """The noise's rms where its size matters (a tolerance, the response check), not the fit's weights:
    :func:`noise_level`, or the spectrum's rms (:func:`noise_colour`) when a low-pass coloured the noise.

    Parameters
    ----------
    y : numpy.ndarray
        The measured output [its unit: m or rad].
    """
    c = noise_colour(y)
    return max(c.rms, 1e-9 * float(np.ptp(y)), 1e-300) if c.coloured else noise_level(y)


#: Second differences more than EDGE_SIGMAS of their own clipped std from their mean are edges (a
#: step's acceleration jump, a saturation, a reset), not noise.  White Gaussian noise puts a fraction
#: 5.7e-7 of its second differences there, so on pure noise the clipped rms is low by < 1e-5.
EDGE_SIGMAS = 5.0


def _noise_differences(y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(diff2(y), mask)``: the second differences and those that are noise, not an edge.

    Those beyond :data:`EDGE_SIGMAS` standard deviations (``scipy.stats.sigmaclip``, iterated) are
    edges, but never one within 2 quanta (a quantised sensor's error, uniform in +-q/2, has second
    differences anywhere within +-2q; q is the smallest nonzero step between samples).
    """
    d = np.diff(y, 2)
    q = quantum(y)
    c = sigmaclip(d, EDGE_SIGMAS, EDGE_SIGMAS)
    bound = max(c.upper, -c.lower, 2.0 * q)
    return d, np.abs(d) <= bound


def sensor_noise(y: np.ndarray) -> float:
    """The sensor's noise [unit of y, rms]: :func:`noise_level` without the record's edges.

    For white noise of rms s, ``diff2`` has variance ``(1 + 4 + 1) s^2 = 6 s^2``.  A few second
    differences far above the rest are not noise but edges: a step's acceleration jump, a
    saturation, a reset.  Those beyond :data:`EDGE_SIGMAS` standard deviations are left out, the
    std itself taken without them (``scipy.stats.sigmaclip``, iterated).  A quantised sensor's
    error (uniform in +-q/2) has second differences anywhere within +-2q, so nothing within 2q is
    left out, q being the smallest nonzero step between samples: the clip cannot remove a
    quantised record's only nonzero differences (where a MAD would read 0).  Measured on the
    convergence study's twelve 0.2 s steps (2 nm noise): within 4 % of each record's own noise;
    on its 2 s loops the same as :func:`noise_level` to the digits printed.  Coloured noise
    (:func:`noise_colour`): its spectrum's rms.

    Parameters
    ----------
    y : numpy.ndarray
        The measured output [its unit: m or rad].

    Returns
    -------
    float
        The noise's rms [unit of y], at least 1e-9 of its range.
    """
    y = np.asarray(y, float)
    s = 0.0
    if len(y) > 2:
        c = noise_colour(y)
        if c.coloured:
            s = c.rms
        else:
            d, keep = _noise_differences(y)
            s = float(np.sqrt(np.mean(d[keep] ** 2) / 6.0))
    return max(s, 1e-9 * float(np.ptp(y)), 1e-300)


@dataclass(frozen=True)
class NoiseColour:
    """The noise of a record as :func:`noise_colour` estimates it.

    Parameters
    ----------
    rms : float
        The noise's rms [unit of y] (the white estimate when not ``coloured``).
    coloured : bool
        Whether its variance is significantly above what second differences assume (white noise).
    factor : float
        Its variance over the white estimate's, ``var(n) / (var(diff2 n)/6)`` (1 when white).
    tau : float
        Its integrated autocorrelation ``1 + 2 sum_k rho_k = S(0) / (2 var)`` (one-sided density in
        cycles per sample): the factor by which correlated noise carries less information on a slow
        parameter than white noise of its variance (1 when white).
    lag1 : float
        Its lag-1 autocorrelation (0 when white).
    freq, psd : numpy.ndarray or None
        The noise's one-sided spectral density [unit^2 per (cycle/sample)] at frequencies [cycles/sample]
        (None when white).
    """

    rms: float
    coloured: bool = False
    factor: float = 1.0
    tau: float = 1.0
    lag1: float = 0.0
    freq: np.ndarray | None = None
    psd: np.ndarray | None = None


#: Longest Welch segment of :func:`noise_colour` [samples]: 39 Hz bins at 10 kHz, 0.8 Hz at 200 Hz.
NOISE_SEGMENT = 256
#: Relative standard error of one median-averaged Welch bin of K segments (periodogram ordinates of
#: Gaussian noise are exponential: the sample median's std is 1/sqrt(K) of its mean over ln 2).
MEDIAN_BIN_STD = 1.0 / math.log(2.0)
#: The white-noise spread of the variance factor is this multiple of the independent-bin formula
#: (Hann windows make adjacent bins correlated, equivalent noise bandwidth 1.5 bins: sqrt(1.5) = 1.22;
#: measured on 200 white records each of 2000 / 5000 / 20000 samples: std 0.044 / 0.028 / 0.013,
#: 1.32-1.38x the formula).
BIN_CORRELATION = 1.35
#: A factor more than this many of its standard errors above 1 is coloured noise (one-sided, a
#: low-pass reddens noise; white records of 200 seeds reached at most 2.6 standard errors).
COLOUR_SIGMAS = 4.0


def noise_colour(y: np.ndarray) -> NoiseColour:
    """The noise of ``y`` from its spectrum: the level where the signal is absent.

    Assumptions: the signal's spectrum falls steeply above its band (a mechanical stage's position), the
    noise's is flat below its own bandwidth (white noise through the sensor's low-pass, an anti-alias
    filter) and falls or stays flat above it.  The second differences (edges zeroed, as in
    :func:`sensor_noise`) remove the record's slow part before Welch's estimate, median-averaged over
    segments (``scipy.signal.welch(average="median")``) so that a step's transient, in a few segments,
    does not count; divided by the second difference's gain ``16 sin^4(pi f)`` they are the output's
    spectrum.  Going up from the lowest bin, the first bin within 3 standard errors of the median of the
    octave above it is where the signal has gone: below it the noise is taken at that octave's median
    level (the neighbouring band's), and the variance is the integral of that spectrum.  The noise is
    ``coloured`` when that variance exceeds the white estimate ``var(diff2)/6`` (same spectrum, second
    differences' weights) by more than :data:`COLOUR_SIGMAS` standard errors (:data:`BIN_CORRELATION`);
    otherwise nothing changes (white, quantised records: the white estimate).  Measured on the six rigs'
    and the light rig's 2 s, 1 Hz loops and 0.2 s steps at 10 kHz, 2 nm noise through the synthesiser's
    2nd-order 1 kHz / 2 kHz low-pass (rms 0.93 / 1.27 nm): 0.93-1.02 / 0.97-1.04 nm (second differences:
    0.15 / 0.46 nm).  No plateau found (the signal covers the noise's whole band): white.

    Parameters
    ----------
    y : numpy.ndarray
        The measured output [its unit: m or rad].
    """
    from scipy.signal import welch

    y = np.asarray(y, float)
    if len(y) < 66:
        return NoiseColour(rms=0.0)
    d, keep = _noise_differences(y)
    d = np.where(keep, d, 0.0)
    white = float(np.mean(d ** 2) / 6.0)
    n = len(d)
    nper = int(min(NOISE_SEGMENT, 2 ** math.floor(math.log2(n / 4))))
    f, P = welch(d, 1.0, nperseg=nper, average="median")
    K = (n - nper) // (nper // 2) + 1
    gain = 16.0 * np.sin(np.pi * f) ** 4
    S = np.zeros_like(P)
    S[1:] = P[1:] / gain[1:]
    J = len(f) - 1
    rel = MEDIAN_BIN_STD / math.sqrt(K)
    start = next((j for j in range(1, J // 2) if S[j] <= (1.0 + 3.0 * rel) * np.median(S[j + 1:2 * j + 2])), None)
    if start is None:
        return NoiseColour(rms=math.sqrt(white))
    S[:start] = float(np.median(S[start + 1:2 * start + 2]))
    var = float(np.trapezoid(S, f))
    w = gain / 6.0
    var_white = float(np.trapezoid(S * w, f))
    if not (var > 0 and var_white > 0):
        return NoiseColour(rms=math.sqrt(white))
    factor = var / var_white
    wn = w / (2.0 * float(np.trapezoid(w, f)))        # weights of mean 1 over the bins
    std = BIN_CORRELATION * rel * math.sqrt(float(np.sum((1.0 - wn[1:]) ** 2))) / J
    if not factor > 1.0 + COLOUR_SIGMAS * std:
        return NoiseColour(rms=math.sqrt(white))
    return NoiseColour(rms=math.sqrt(var), coloured=True, factor=factor, tau=float(S[0]) / (2.0 * var),
                       lag1=float(np.trapezoid(S * np.cos(2 * np.pi * f), f)) / var, freq=f, psd=S)


def delayed(exp: Experiment, d: int) -> Experiment:
    """The record as a time-invariant model sees it when its output was measured ``d`` samples late.

    A sensor or DAQ delay makes y_meas(t_k) = q(t_k - d Ts) (the ADC at the start of a cycle, the DAC
    at its end, a sensor's analog low-pass; docs/identification.md, "A sensor/DAQ delay").  The model's
    equations (2)-(6) do not depend on time, so that is the model driven by the input held d samples
    longer: the input of sample k is paired with the output of sample k + d, and the first d outputs
    (before the first logged input reached the sensor) and the last d inputs (not seen yet) are dropped.
    The time axis is the output's.  ``d = 0``: the record itself.

    Parameters
    ----------
    exp : Experiment
        The record as logged.
    d : int
        Delay [samples], 0 <= d < len(exp).
    """
    if d <= 0:
        return exp
    n = len(exp) - d
    head = lambda a: None if a is None else a[:n]  # noqa: E731 -- the command side (input, reference, force)
    meta = dict(exp.metadata, delay_samples=int(d))
    return Experiment(exp.name, exp.kind, exp.time[d:], exp.voltage[:n], exp.measurement[d:], exp.sample_time,
                      head(exp.reference), head(exp.force), {k: v[d:] for k, v in exp.extra.items()}, meta,
                      exp.path, exp.sources, exp.extra_units, exp.implausible)


def decimate(exp: Experiment, factor: int) -> Experiment:
    """Every ``factor``-th sample, for a fast first stage.

    The measurement is sampled; the input is the mean over each block of ``factor``
    samples, held (ZOH) over ``factor * Ts``.  Holding the block's first sample instead
    delays the input by half a block, which biases the LuGre parameters of a thin loop
    (measured on the paper's 1 Hz loop at 1 kHz: Fs 4.4 instead of 10).

    Parameters
    ----------
    exp : Experiment
        The record.
    factor : int
        Samples per block (1: the record itself).

    Returns
    -------
    Experiment
    """
    if factor <= 1:
        return exp
    n = len(exp) // factor
    sl = slice(0, n * factor, factor)
    mean = lambda a: None if a is None else a[:n * factor].reshape(n, factor).mean(axis=1)  # noqa: E731
    return Experiment(f"{exp.name}/{factor}", exp.kind, exp.time[sl], mean(exp.voltage),
                      exp.measurement[sl], exp.sample_time * factor,
                      None if exp.reference is None else exp.reference[sl],
                      mean(exp.force), {}, dict(exp.metadata), exp.path)


#: Longest smoothing window tried by :func:`smoothing_window` [s].
SMOOTHING_MAX_SPAN = 20e-3


def smoothing_window(y: np.ndarray, Ts: float, max_span: float = SMOOTHING_MAX_SPAN) -> int:
    """The longest quadratic Savitzky-Golay window that removes no more than the noise.

    Windows from 5 samples up, each 1.5x the last, to ``max_span``: a window is accepted while
    the rms of ``y`` minus its smoothed self stays within 10 % of what the noise alone would
    leave (:func:`_noise_left`: white noise of :func:`noise_level`, or a coloured noise's spectrum,
    which a window passes more of).  A slow record (a 1 Hz loop) gets a long window and
    clean derivatives; a step with a millisecond transient a short one, which keeps the
    transient (measured: a 4 ms window on a P-loop step doubled the equation error at the truth).

    Parameters
    ----------
    y : numpy.ndarray
        The measured output [m].
    Ts : float
        Sample time [s].
    max_span : float, optional
        Longest window [s].

    Returns
    -------
    int
        Odd window length in samples (below 5 only for a record shorter than that).
    """
    n = len(y)
    if n < 5:
        return n if n % 2 else n - 1
    s = noise_level(y)
    colour = noise_colour(y)
    best, m = 5, 5.0
    while True:
        win = int(round(m)) | 1
        if win > n or win * Ts > max_span:
            break
        r = y - savgol_filter(y, win, 2)
        if float(np.sqrt(np.mean(r * r))) > 1.1 * _noise_left(win, s, colour):
            break
        best = win
        m *= 1.5
    return best


def _noise_left(win: int, s: float, colour: NoiseColour) -> float:
    """The rms that noise leaves in ``y - savgol_filter(y, win, 2)``.

    White noise of rms ``s``: ``s sqrt(1 - h0)``, a quadratic window of m samples keeping the fraction
    h0 = 3(3m^2 - 7)/(4m(m^2 - 4)) of its variance.  Coloured noise (:func:`noise_colour`): the integral of
    its spectrum times ``|1 - H(f)|^2``, H the window's (symmetric) frequency response.
    """
    if not colour.coloured:
        h0 = 3.0 * (3.0 * win * win - 7.0) / (4.0 * win * (win * win - 4.0))
        return s * math.sqrt(max(1.0 - h0, 1e-12))
    from scipy.signal import savgol_coeffs

    c = savgol_coeffs(win, 2)
    k = np.arange(win) - win // 2
    H = np.cos(2.0 * np.pi * np.outer(colour.freq, k)) @ c
    return math.sqrt(max(float(np.trapezoid(colour.psd * (1.0 - H) ** 2, colour.freq)), 1e-300))


def velocity(y: np.ndarray, Ts: float) -> np.ndarray:
    """Measured velocity: the derivative of the :func:`smoothing_window` fit (np.gradient below 5 samples).

    Parameters
    ----------
    y : numpy.ndarray
        The measured position [m].
    Ts : float
        Sample time [s].

    Returns
    -------
    numpy.ndarray
        Velocity [m/s], one per sample.
    """
    win = smoothing_window(y, Ts)
    if win < 5:
        return np.gradient(y, Ts)
    return savgol_filter(y, win, 2, deriv=1, delta=Ts)


def starts_at_rest(exp: Experiment, offset: bool) -> bool:
    """Whether ``exp`` starts at rest: over its lead-in (the module's REST_* constants) the input
    is zero and the output flat at zero -- or at any level when an output ``offset`` is estimated
    (the sensor's zero).  Then the initial state is the rest state of zero input (velocity 0,
    stage and bristles undeflected, eq. (6)), not a free nuisance: measured on the convergence
    study's 0.2 s step of truth 10, the fit with free initial states put the initial velocity at
    140x the record's peak and the bristles at -4.9 um, and its parameters simulated from rest
    missed the record by 19x the noise (Sum of squares 38 032 against the truth's 2 028).

    Parameters
    ----------
    exp : Experiment
        The record.
    offset : bool
        An output offset is estimated for it.
    """
    n = max(REST_LEAD_SAMPLES, int(math.ceil(REST_LEAD_IN / exp.sample_time)))
    u = np.atleast_2d(np.asarray(exp.voltage, float).T).T
    y = np.asarray(exp.measurement, float)
    if len(y) < 4 * n:
        return False
    scale = np.max(np.abs(u), axis=0)
    if not np.all(np.abs(u[:n]) <= REST_INPUT * np.where(scale > 0, scale, 1.0)):
        return False
    tol = REST_OUTPUT * noise_rms(y)
    level = 0.0 if not offset else float(np.mean(y[:n]))
    return bool(np.max(np.abs(y[:n] - level)) <= tol)


def default_abs_eps(exp: Experiment) -> float:
    """Smoothing of |q2dot| [m/s]: a power of ten below 1e-3 of the rms velocity and below
    1e-2 noise / duration.

    The second bound keeps the smoothing's bias under the noise: at rest the smooth
    sqrt(q2dot^2 + eps^2) lets the bristle state of eq. (6) relax at sigma0*eps/g, which moves
    the position by about sigma0*eps*T/K2 over a record of T seconds (measured on a 0.2 s P-loop
    step: eps = 1e-7 m/s biased M2 by 4 % and put the fit's simulation at 1.2x the truth's misfit;
    1e-10 and below: no bias).  A power of ten keeps the compiled kernels cached across records.

    Parameters
    ----------
    exp : Experiment
        A slave record.

    Returns
    -------
    float
        eps [m/s].
    """
    v = velocity(exp.measurement, exp.sample_time)
    rms = float(np.sqrt(np.mean(v ** 2)))
    bound = min(1e-3 * rms, 1e-2 * noise_level(exp.measurement) / max(exp.duration, exp.sample_time))
    return 10.0 ** math.floor(math.log10(max(bound, 1e-300)))


def inputs(exp: Experiment, nu: int) -> np.ndarray:
    """The model inputs of a record, ``nu x N``: the voltage [V] and the force [N] (0 when not logged).

    Parameters
    ----------
    exp : Experiment
        The record.
    nu : int
        Number of inputs of the model (2).
    """
    force = np.zeros(len(exp)) if exp.force is None else exp.force
    return np.vstack([exp.voltage, force])[:nu]


@dataclass
class Record:
    """One experiment prepared for the NLP (:func:`make_record`).

    Parameters
    ----------
    exp : Experiment
        The record.
    kernels : StepKernels
        The compiled step of its model at its sample time.
    y : numpy.ndarray
        Measured output [m or rad].
    U : numpy.ndarray
        Inputs, nu x N [V, N].
    sigma : float
        Noise level [unit of y] (:func:`noise_level`).
    D : numpy.ndarray
        State scales (each state's range) [units of the states].
    O : float
        Offset scale [unit of y].
    offset : bool
        Whether an output offset is estimated.
    X0 : numpy.ndarray
        Initial guess of the states, nx x N [physical units].
    off0 : float
        Initial guess of the offset [unit of y].
    bias : bool
        Whether a constant actuator bias [V] is estimated: the kernels' model is
        :func:`telemicro_id.models.biased_model` and the bias is the last state.
    """

    exp: Experiment
    kernels: object
    y: np.ndarray
    U: np.ndarray
    sigma: float
    D: np.ndarray
    O: float
    offset: bool
    X0: np.ndarray      # initial guess of the states (physical), nx x N
    off0: float
    bias: bool = False

    @property
    def N(self) -> int:
        return len(self.y)

    @property
    def Ts(self) -> float:
        return self.exp.sample_time


def state_guess(model_name: str, exp: Experiment, params: ParameterSet, offset: bool,
                 x0: Sequence[float] | None = None, states: np.ndarray | None = None,
                 bias0: float | None = None):
    """Initial state trajectory: a given one, or the simulation at the start parameters.

    A simulated start is feasible (every defect zero), so IPOPT begins on the model's own
    trajectory and only has to reduce the misfit.  Measured: started with the position
    taken from the data (zero misfit, large defects) the same fit wanders for 100+
    iterations or ends in a wrong basin; started from the simulation it converges in ~15.
    (With the bristle state along the measured path as well -- the equation-error candidates'
    :meth:`telemicro_id.equation_error.EECandidate.path_states` -- the data is the better start.)

    Parameters
    ----------
    model_name : {"master", "slave"}
    exp : Experiment
        The record.
    params : ParameterSet
        Parameters of the simulation.
    offset : bool
        Whether an output offset is estimated (its guess is the mean residual).
    x0 : sequence of float, optional
        Initial state of the simulation [physical units] (default at rest).
    states : numpy.ndarray, optional
        A given trajectory, nx x N [physical units].
    bias0 : float, optional
        With an actuator bias estimated: its guess [V], simulated and appended as the last state
        (to a given trajectory of the physical states as well).

    Returns
    -------
    (numpy.ndarray, float)
        The trajectory and the offset guess.
    """
    y = exp.measurement
    model = master_model() if model_name == "master" else slave_model(0.0, params.structure)
    if states is None:
        U = inputs(exp, model.nu)
        if bias0:
            U = U + np.eye(model.nu, 1) * bias0
        states = model.simulate(params, U.T, x0=None if x0 is None else list(x0)[:model.nx],
                                Ts=exp.sample_time).T
    states = np.asarray(states, float)
    if bias0 is not None and states.shape[0] == model.nx:
        states = np.vstack([states, np.full(states.shape[1], float(bias0))])
    off0 = float(np.mean(y - states[0])) if offset else 0.0
    return states, off0


def make_record(model_name: str, exp: Experiment, params: ParameterSet, offset: bool,
                abs_eps: float, states=None, x0=None, bias: bool = False, bias0: float = 0.0) -> Record:
    """A :class:`Record` of ``exp`` for the NLP at ``params``.

    Parameters
    ----------
    model_name : {"master", "slave"}
    exp : Experiment
        The record (of that model).
    params : ParameterSet
        Start parameters (for the state guess).
    offset : bool
        Estimate an output offset.
    abs_eps : float
        Smoothing of |q2dot| [m/s] (slave).
    states : numpy.ndarray, optional
        The state guess, nx x N (default: the simulation at ``params``).
    x0 : sequence of float, optional
        Initial state of that simulation.
    bias : bool
        Estimate a constant actuator bias [V] (one more state, :func:`telemicro_id.models.biased_model`).
    bias0 : float
        Its guess [V].
    """
    if exp.model != model_name:
        raise ParameterError(f"{exp.path}: a {exp.kind} experiment belongs to the {exp.model} model, "
                             f"not to --model {model_name}")
    if model_name == "slave":
        k = step_kernels(model_name, exp.sample_time, abs_eps, bias=bias, structure=params.structure,
                         signs=params.signs())
    else:
        k = step_kernels(model_name, exp.sample_time, 0.0, bias=bias)
    X0, off0 = state_guess(model_name, exp, params, offset, x0=x0, states=states,
                           bias0=float(bias0) if bias else None)
    D = np.maximum(np.max(np.abs(X0), axis=1), 1e-300)
    D[0] = max(D[0], float(np.ptp(exp.measurement)))
    if model_name == "slave":
        n_in = params.structure.elements + params.structure.creep
        # bristle and creep states (positions)
        D[2:2 + n_in] = np.maximum(D[2:2 + n_in], 1e-3 * D[0])
    if bias:  # the bias in units of the voltage's range
        D[-1] = max(float(np.max(np.abs(exp.voltage))), abs(float(bias0)), 1e-3)
    O = max(float(np.max(np.abs(exp.measurement))), D[0])
    return Record(exp, k, exp.measurement.astype(float), inputs(exp, k.model.nu),
                   noise_level(exp.measurement), D, O, offset, X0, off0, bias)



def auto_offset(exp: Experiment) -> bool:
    """A record that does not start near zero has an arbitrary sensor zero: fit an offset.

    Parameters
    ----------
    exp : Experiment
        The record.
    """
    y = exp.measurement
    return bool(abs(y[0]) > 5.0 * noise_rms(y) + 1e-2 * float(np.ptp(y)))



def decimation_factor(exp: Experiment, target_Ts: float, min_samples: int = 5000) -> int:
    """Samples per block that bring a long record near ``target_Ts`` (1: keep it as it is).

    Parameters
    ----------
    exp : Experiment
        The record.
    target_Ts : float
        Sample time of the decimated stages [s].
    min_samples : int, optional
        A shorter record is kept at its own rate.
    """
    if len(exp) < min_samples or exp.sample_time >= target_Ts / 1.5:
        return 1
    return max(1, int(round(target_Ts / exp.sample_time)))

