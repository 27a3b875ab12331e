"""A rig simulator that writes logged experiments from a parameter set (``telemicro-id synth``).

It runs the models of :mod:`telemicro_id.models` at the sample time (10 kHz by default) and
measures them with realistic sensors:

* master: incremental encoder quantised to 0.5 deg (paper §2);
* slave: capacitive position sensor with white noise of a few nanometres (default 2 nm rms),
  optionally low-pass filtered (causal Butterworth, as a sensor amplifier would).

The experiments are the paper's (§3): the master 24 V step; the slave step inside the P loop
of §3.4.1 (v = P*(v_ref - c*q_measured), P = 1.031, 52 V, c = 1.04e6 V/m, docs/model_notes.md); the
slave 10 V sine at 1 Hz and at other frequencies.  The voltage logged is the one applied.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Callable

import numpy as np
from scipy.signal import butter, lfilter

from .experiments import Experiment, save_experiment
from .models import master_model, slave_model
from .parameters import ParameterSet, paper_parameters

__all__ = [
    "ENCODER_RESOLUTION",
    "synth_master_step",
    "synth_slave_step",
    "synth_slave_sine",
    "delay_output",
    "synth_slave_tracking",
    "synth_paper_set",
    "paper_set",
]

#: Master encoder resolution, 0.5 degree (paper §2).
ENCODER_RESOLUTION = math.radians(0.5)
#: Slave position-sensor noise [m rms].
SLAVE_NOISE = 2e-9
#: Position feedback gain of the §3.4.1 P loop [V/m] (docs/model_notes.md: K2 + K'*P*c = M2*wn^2).
STEP_FEEDBACK_GAIN = 1.04e6


def _lowpass(y: np.ndarray, cutoff: float | None, Ts: float) -> np.ndarray:
    if not cutoff:
        return y
    b, a = butter(2, cutoff, fs=1.0 / Ts)
    return lfilter(b, a, y - y[0]) + y[0]


def delay_output(exp: Experiment, d: int) -> Experiment:
    """The record with its output measured ``d`` samples late: y_meas[k] = y[k - d] (the first d samples
    hold y[0], the sensor's reading before the record), as a DAQ that reads the sensor ``d`` cycles after
    it applied the voltage (docs/identification.md, "A sensor/DAQ delay").  The input is as applied.

    Parameters
    ----------
    exp : Experiment
        A synthetic record.
    d : int
        Delay [samples], >= 0.
    """
    if d <= 0:
        return exp
    y = np.concatenate([np.full(d, exp.measurement[0]), exp.measurement[:-d]])
    return Experiment(exp.name, exp.kind, exp.time, exp.voltage, y, exp.sample_time, exp.reference, exp.force,
                      dict(exp.extra), dict(exp.metadata, output_delay_samples=int(d)), exp.path)


def _run(model, params: ParameterSet, law: Callable[[int, float], float], N: int, Ts: float,
         sensor: Callable[[float], float]):
    """Step the model N samples; ``law(k, y_k)`` gives the voltage applied over sample k."""
    step = model.step(Ts)
    p = params.vector()
    x = np.zeros(model.nx)
    v = np.empty(N)
    y = np.empty(N)
    for k in range(N):
        y[k] = sensor(float(x[0]))
        v[k] = law(k, y[k])
        x = np.asarray(step(x, [v[k], 0.0], p)).ravel()
    return v, y


def _meta(params: ParameterSet, command: str, **kw) -> dict:
    return {
        "synthetic": True,
        "generator": "telemicro-id synth",
        "command": command,
        "truth": {n: params[n] for n in params},
        **kw,
    }


def synth_master_step(params: ParameterSet | None = None, voltage: float = 24.0,
                      duration: float = 0.2, t_step: float = 0.01, Ts: float = 1e-4,
                      resolution: float = ENCODER_RESOLUTION, seed: int = 0,
                      name: str = "master_step_24V") -> Experiment:
    """Master voltage step (paper §3.2) measured by a quantised encoder.

    Parameters
    ----------
    params : ParameterSet, optional
        Master parameters (default: Table I).
    voltage : float
        Step height [V], applied from ``t_step`` on.
    resolution : float
        Encoder resolution [rad]; the measured angle is ``round(theta/res)*res``.
    duration : float, optional
        Record length [s].
    t_step : float, optional
        Time of the step [s].
    Ts : float, optional
        Sample time [s].
    seed : int, optional
        Seed of the noise.
    name : str, optional
        Record name.
    """
    params = params or paper_parameters("master")
    N = int(round(duration / Ts))
    k_step = int(round(t_step / Ts))
    enc = lambda th: round(th / resolution) * resolution  # noqa: E731
    v, y = _run(master_model(), params, lambda k, _y: voltage if k >= k_step else 0.0, N, Ts, enc)
    meta = _meta(params, "telemicro-id synth master_step", step_voltage=voltage, step_time=t_step,
                 encoder_resolution_rad=resolution, seed=seed)
    return Experiment(name, "master_step", np.arange(N) * Ts, v, y, Ts, metadata=meta)


def synth_slave_step(params: ParameterSet | None = None, reference: float = 52.0,
                     P: float = 1.031, feedback_gain: float = STEP_FEEDBACK_GAIN,
                     duration: float = 0.2, t_step: float = 0.005, Ts: float = 1e-4,
                     noise: float = SLAVE_NOISE, cutoff: float | None = None, seed: int = 0,
                     name: str = "slave_step_52V") -> Experiment:
    """Slave step inside the P loop of §3.4.1: v = P*(reference - c*q_measured).

    The logged ``voltage`` is the voltage applied to the stage, ``reference`` the 52 V step.

    Parameters
    ----------
    params : ParameterSet, optional
        Slave parameters (default Tables II-III).
    reference : float, optional
        Step of the reference [V].
    P : float, optional
        Proportional gain of the loop.
    feedback_gain : float, optional
        Position feedback c [V/m] (docs/model_notes.md).
    duration : float, optional
        Record length [s].
    t_step : float, optional
        Time of the step [s].
    Ts : float, optional
        Sample time [s].
    noise : float, optional
        Sensor noise [m rms].
    cutoff : float, optional
        Sensor low-pass cut-off [Hz] (None: none).
    seed : int, optional
        Seed of the noise.
    name : str, optional
        Record name.
    """
    params = params or paper_parameters("slave")
    rng = np.random.default_rng(seed)
    N = int(round(duration / Ts))
    k_step = int(round(t_step / Ts))
    ref = np.where(np.arange(N) >= k_step, reference, 0.0)
    sensor = lambda q: q + noise * rng.standard_normal()  # noqa: E731
    v, y = _run(slave_model(), params, lambda k, yk: P * (ref[k] - feedback_gain * yk), N, Ts, sensor)
    y = _lowpass(y, cutoff, Ts)
    meta = _meta(params, "telemicro-id synth slave_step", loop_gain_P=P,
                 feedback_gain_V_per_m=feedback_gain, step_reference=reference, step_time=t_step,
                 noise_m_rms=noise, lowpass_hz=cutoff, seed=seed)
    return Experiment(name, "slave_step", np.arange(N) * Ts, v, y, Ts, reference=ref, metadata=meta)


def synth_slave_sine(params: ParameterSet | None = None, amplitude: float = 10.0,
                     frequency: float = 1.0, duration: float | None = None, Ts: float = 1e-4,
                     noise: float = SLAVE_NOISE, cutoff: float | None = None, seed: int = 0,
                     name: str | None = None) -> Experiment:
    """Slave open-loop sine v = amplitude*sin(2*pi*f*t), the hysteresis loop of §3.4.2.

    ``duration`` defaults to 3 periods, at least 0.5 s.

    Parameters
    ----------
    params : ParameterSet, optional
        Slave parameters (default Tables II-III).
    amplitude : float, optional
        Voltage amplitude [V].
    frequency : float, optional
        Frequency [Hz].
    duration : float, optional
        Record length [s] (default 3 periods, at least 0.5 s).
    Ts : float, optional
        Sample time [s].
    noise : float, optional
        Sensor noise [m rms].
    cutoff : float, optional
        Sensor low-pass cut-off [Hz] (None: none).
    seed : int, optional
        Seed of the noise.
    name : str, optional
        Record name.
    """
    params = params or paper_parameters("slave")
    rng = np.random.default_rng(seed)
    duration = duration or max(3.0 / frequency, 0.5)
    N = int(round(duration / Ts))
    t = np.arange(N) * Ts
    u = amplitude * np.sin(2 * np.pi * frequency * t)
    sensor = lambda q: q + noise * rng.standard_normal()  # noqa: E731
    v, y = _run(slave_model(), params, lambda k, _y: u[k], N, Ts, sensor)
    y = _lowpass(y, cutoff, Ts)
    meta = _meta(params, "telemicro-id synth slave_sine", amplitude_V=amplitude,
                 frequency_hz=frequency, noise_m_rms=noise, lowpass_hz=cutoff, seed=seed)
    name = name or f"slave_sine_{frequency:g}Hz".replace(".", "p")
    return Experiment(name, "slave_sine", t, v, y, Ts, metadata=meta)


def synth_slave_tracking(params: ParameterSet | None = None, amplitude: float = 10e-6,
                         frequency: float = 1.0, duration: float | None = None, kp: float | None = None,
                         ki: float | None = None, v_max: float = 150.0, Ts: float = 1e-4,
                         noise: float = SLAVE_NOISE, seed: int = 0, name: str | None = None) -> Experiment:
    """The slave in a PI position loop tracking a sine, as a lab records one (a closed-loop log).

    v = kp e + ki int(e) dt, e = r - q_measured, r = amplitude*sin(2 pi f t), saturated at
    +-``v_max``; the logged ``voltage`` is the one applied (measurement noise fed back included),
    ``reference`` the sine.  Gains default to a loop of about 20 Hz bandwidth on the static gain
    K'/K2 (kp = 0.2 K2/K', ki = 2 pi 20 K2/K').

    Parameters
    ----------
    params : ParameterSet, optional
        Slave parameters (default Tables II-III).
    amplitude : float, optional
        Reference amplitude [m].
    frequency : float, optional
        Reference frequency [Hz].
    duration : float, optional
        Record length [s] (default 3 periods, at least 0.5 s).
    kp, ki : float, optional
        Proportional [V/m] and integral [V/(m s)] gains.
    v_max : float, optional
        Amplifier limit [V].
    Ts : float, optional
        Sample time [s].
    noise : float, optional
        Sensor noise [m rms].
    seed : int, optional
        Seed of the noise.
    name : str, optional
        Record name.
    """
    params = params or paper_parameters("slave")
    rng = np.random.default_rng(seed)
    duration = duration or max(3.0 / frequency, 0.5)
    N = int(round(duration / Ts))
    t = np.arange(N) * Ts
    ref = amplitude * np.sin(2 * np.pi * frequency * t)
    gain = max(params["K2"], 1e3) / params["K_prime"]  # V per m of static deflection
    kp = 0.2 * gain if kp is None else kp
    ki = 2 * np.pi * 20.0 * gain if ki is None else ki
    integ = [0.0]

    def law(k, yk):
        e = ref[k] - yk
        integ[0] += e * Ts
        return float(np.clip(kp * e + ki * integ[0], -v_max, v_max))

    sensor = lambda q: q + noise * rng.standard_normal()  # noqa: E731
    v, y = _run(slave_model(), params, law, N, Ts, sensor)
    meta = _meta(params, "telemicro-id synth slave_tracking", reference_amplitude_m=amplitude,
                 frequency_hz=frequency, kp_V_per_m=kp, ki_V_per_m_s=ki, v_max_V=v_max, noise_m_rms=noise,
                 seed=seed)
    name = name or f"slave_tracking_{frequency:g}Hz".replace(".", "p")
    return Experiment(name, "slave_response", t, v, y, Ts, reference=ref, metadata=meta)


def synth_paper_set(out_dir: str | Path, master: ParameterSet | None = None,
                    slave: ParameterSet | None = None, seed: int = 0,
                    validation_frequencies=(0.5, 3.0, 10.0)) -> list[Path]:
    """Write the paper's three experiments (+ slave sines at other frequencies) to ``out_dir``.

    Parameters
    ----------
    out_dir : str or Path
        Output directory.
    master : ParameterSet, optional
        Master parameters (default Table I).
    slave : ParameterSet, optional
        Slave parameters (default Tables II-III).
    seed : int, optional
        Seed of the noise.
    validation_frequencies : sequence of float, optional
        Frequencies of the validation sines [Hz].
    """
    out = Path(out_dir)
    return [save_experiment(e, out / f"{e.name}.csv") for e in paper_set(master, slave, seed, validation_frequencies)]


def paper_set(master: ParameterSet | None = None, slave: ParameterSet | None = None, seed: int = 0,
              validation_frequencies=(0.5, 3.0, 10.0)) -> list[Experiment]:
    """The experiments :func:`synth_paper_set` writes (the paper's section 3, + slave sines), not written.

    Parameters
    ----------
    master, slave : ParameterSet, optional
        As :func:`synth_paper_set`.
    seed : int, optional
        Seed of the noise.
    validation_frequencies : sequence of float, optional
        Frequencies of the validation sines [Hz].
    """
    exps = [
        synth_master_step(master, seed=seed),
        synth_slave_step(slave, seed=seed + 1),
        synth_slave_sine(slave, frequency=1.0, seed=seed + 2),
    ]
    return exps + [synth_slave_sine(slave, frequency=f, seed=seed + 3 + i)
                   for i, f in enumerate(validation_frequencies)]
