"""Candidates beyond the shipped family member on piezo-dbo (issue 15 item 5), measured Python-side.

    PYTHONPATH=. .venv/bin/python benchmarks/family_candidates.py residual
    NFEV=150 PYTHONPATH=. .venv/bin/python benchmarks/family_candidates.py q1 q1c1 q1c2 kpos q_kpos ...

``residual``: the shipped ``data/parameters/piezo_dbo_family.json`` simulated from rest on the
whole record, its residual on the unseen 20-40 s split into harmonics of the 1 Hz input, a slow
drift (1 s mean of the non-periodic rest) and what remains, and the NRMSE left if each part were
removed (docs/real_data.md, "What is left").

Candidates (names in ``C`` below): each fitted by ``scipy.optimize.least_squares`` (trf,
finite differences, at most ``NFEV`` residuals) on 1-20 s from an estimated initial (q2, z),
Fc = Fs, M2 and K2 held, starting from the shipped member, and scored on 20-40 s simulated from
rest on the whole record (offset fitted there, as ``telemicro-id validate --score 20:40``).
Creep time constants are free (log scale).  ``kpos`` candidates add a force K_pos q2^2 to the
spring side of (5') -- NOT a member of the contract: it enters as the external force column
F2 = -K_pos q2^2, the simulation repeated until q2 changes by < 1e-6 of its range (a fixed point of
the simulation is the solution of the ODE with the term).  One JSON line per candidate.
"""
import sys, time, json, numpy as np
from pathlib import Path
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from scipy.optimize import least_squares
from telemicro_contract.parameters import SlaveStructure
from telemicro_id.experiments import load_experiment
from telemicro_id.parameters import load_parameters, ParameterSet
from telemicro_id.models import model_of
rec = load_experiment(str(ROOT / "data/piezo-dbo/piezo_dbo_model.csv"))
ship = dict(load_parameters(str(ROOT / "data/parameters/piezo_dbo_family.json")))
T, V, Y, Ts = rec.time, rec.voltage, rec.measurement, rec.sample_time
i1 = np.searchsorted(T, 1.0); i20 = np.searchsorted(T, 20.0); i40 = len(T)

def sim(vals, st, kpos, i0, i_end, x0=None):
    p = ParameterSet("slave", {n: vals[n] for n in st.spec}, "cand")
    mdl = model_of(p)
    v = V[i0:i_end]; f = np.zeros_like(v)
    q = None
    for it in range(30):
        X = mdl.simulate(p, np.column_stack([v, f]), x0=x0, Ts=Ts)
        qn = mdl.outputs_of(X, p)[:, 0]
        if kpos == 0.0 or not np.all(np.isfinite(qn)):
            return qn
        if q is not None and np.max(np.abs(qn - q)) < 1e-6 * np.max(np.abs(qn)):
            return qn
        q = qn; f = -kpos * q ** 2
    return qn

def build(st, kpos_on):
    """names of free params with transform: ('log', name) or ('lin', name)."""
    free = [("log", "K_prime"), ("log", "sigma0"), ("log", "sigma1"), ("log", "Fs")]
    if st.asymmetry == "quadratic": free.append(("lin", "K_quad"))
    for k, t in st.creep_names: free += [("log", k), ("log", t)]
    for (s0, s1, fc, fs) in st.element_names[1:]: free += [("log", s0), ("log", fs)]
    if kpos_on: free.append(("lin", "K_pos"))
    return free

def start_vals(st):
    v = dict(ship); v.setdefault("K_quad", 0.0)
    if st.asymmetry == "none": v["K_quad"] = 0.0
    taus = [3.0, 0.5, 10.0, 1.0]
    for j, (k, t) in enumerate(st.creep_names):
        if k not in v or j > 0: v[k], v[t] = 0.01 * ship["K2"], taus[j]
    L1 = ship["Fs"] / ship["sigma0"]
    for i, (s0, s1, fc, fs) in enumerate(st.element_names[1:]):
        share = 0.3
        v[s0] = share * ship["sigma0"] * (4.0 if i % 2 == 0 else 0.25)  # shorter / longer
        v[fs] = share * ship["Fs"]; v[s1] = 0.0
    v["K_pos"] = 0.0
    return v

def run(label, st, kpos_on):
    free = build(st, kpos_on); v0 = start_vals(st)
    # K_pos scale: force K_pos q^2 ~ 1% of K2 q at the stroke 5e-5 -> K_pos ~ 0.01*K2/5e-5
    scale = {"K_quad": 0.05, "K_pos": 0.01 * ship["K2"] / 5e-5}
    x0v = np.array([np.log(v0[n]) if tr == "log" else v0[n] / scale[n] for tr, n in free] + [0.0, 0.0])
    def vals_of(x):
        v = dict(v0)
        for (tr, n), xi in zip(free, x):
            v[n] = float(np.exp(xi)) if tr == "log" else float(xi) * scale[n]
        for (s0, s1, fc, fs) in st.element_names: v[fc] = v[fs]  # Fc = Fs (Stribeck flat, as shipped)
        return v
    ym = Y[i1:i20]
    def resid(x):
        v = vals_of(x)
        q0, z0 = x[-2] * 1e-5, x[-1] * 1e-5
        xs = np.zeros(len(st.states)); xs[0] = q0; xs[2] = z0
        for j, n in enumerate(st.states):
            if n.startswith("w_cr"): xs[j] = q0
        y = sim(v, st, v.get("K_pos", 0.0), i1, i20, xs)
        r = ym - y; r = r - r.mean()
        return np.where(np.isfinite(r), r / 7.2e-8, 1e6)
    t0 = time.time()
    sol = least_squares(resid, x0v, method="trf", diff_step=1e-4, x_scale="jac", max_nfev=int(__import__("os").environ.get("NFEV", "150")))
    dt = time.time() - t0
    v = vals_of(sol.x)
    rin = resid(sol.x) * 7.2e-8
    ins = np.linalg.norm(rin) / np.linalg.norm(ym - ym.mean())
    yw = sim(v, st, v.get("K_pos", 0.0), 0, i40)
    m = T >= 20
    r = Y[m] - yw[m]; r -= r.mean(); uns = np.linalg.norm(r) / np.linalg.norm(Y[m] - Y[m].mean())
    n = len(ym); k = len(free) + 3
    bic = n * np.log(np.sum(rin ** 2) / n) + k * np.log(n)
    out = dict(label=label, insample=100 * ins, unseen=100 * uns, bic=float(bic), k=k, time=dt, nfev=sol.nfev,
               status=sol.status, values={n: v[n] for _, n in free})
    print(json.dumps(out), flush=True)
    return out

C = {
 "q1": (SlaveStructure(1, "quadratic", 0), False),
 "q1c1": (SlaveStructure(1, "quadratic", 1), False),
 "q1c2": (SlaveStructure(1, "quadratic", 2), False),
 "q1c3": (SlaveStructure(1, "quadratic", 3), False),
 "kpos": (SlaveStructure(1, "none", 0), True),
 "q_kpos": (SlaveStructure(1, "quadratic", 0), True),
 "q_kpos_c1": (SlaveStructure(1, "quadratic", 1), True),
 "q_kpos_c2": (SlaveStructure(1, "quadratic", 2), True),
 "n2_q": (SlaveStructure(2, "quadratic", 0), False),
 "n2_q_c1": (SlaveStructure(2, "quadratic", 1), False),
 "n2_q_kpos_c1": (SlaveStructure(2, "quadratic", 1), True),
}
def residual():
    from telemicro_id.simulate import simulate_experiment
    t, ym = rec.time, rec.measurement
    y = simulate_experiment(load_parameters(str(ROOT / 'data/parameters/piezo_dbo_family.json')), rec)
    m = (t >= 20) & (t < 40)
    r = ym[m] - y[m]; r = r - r.mean()
    ss = np.sqrt(np.mean((ym[m]-ym[m].mean())**2))
    print("NRMSE unseen", np.sqrt(np.mean(r**2))/ss*100)
    tt = t[m]
    f = 1.0
    def fitcols(hs):
        cols=[np.ones_like(tt)]
        for h in hs: cols += [np.sin(2*np.pi*h*f*tt), np.cos(2*np.pi*h*f*tt)]
        A=np.column_stack(cols); c=np.linalg.lstsq(A,r,rcond=None)[0]; return A@c, c
    per,c = fitcols(range(1,40))
    print("rms resid %.4f um, periodic %.4f, nonperiodic %.4f" % (np.sqrt(np.mean(r**2))*1e6, np.sqrt(np.mean(per**2))*1e6, np.sqrt(np.mean((r-per)**2))*1e6))
    for h in range(1,11):
        a=np.hypot(c[2*h-1],c[2*h]); print(" harmonic %d amp %.4f um" % (h, a*1e6))
    odd,_=fitcols(range(1,40,2)); even,_=fitcols(range(2,40,2))
    print("odd rms %.4f even rms %.4f" % (np.sqrt(np.mean(odd**2))*1e6, np.sqrt(np.mean(even**2))*1e6))
    rest = r - per
    k = 200
    drift = np.convolve(rest, np.ones(k)/k, mode="same")
    print("drift(1s mean) rms %.4f, rest rms %.4f" % (np.sqrt(np.mean(drift**2))*1e6, np.sqrt(np.mean((rest-drift)**2))*1e6))
    # NRMSE contributions
    for name, part in [("periodic", per), ("odd", odd), ("even", even), ("drift", drift), ("rest", rest-drift)]:
        print(" NRMSE if only %s removed: %.3f %%" % (name, np.sqrt(np.mean((r-part)**2))/ss*100))
    # spectrum of residual (non-harmonic): low freq content
    R = np.fft.rfft(r*np.hanning(len(r))); fr = np.fft.rfftfreq(len(r), d=tt[1]-tt[0])
    P = np.abs(R)**2; P/=P.sum()
    for lo,hi in [(0,0.2),(0.2,0.9),(0.9,1.1),(1.1,1.9),(1.9,2.1),(2.1,2.9),(2.9,3.1),(3.1,10),(10,100)]:
        print(" band %.1f-%.1f Hz: %.1f %% of power" % (lo,hi,100*P[(fr>=lo)&(fr<hi)].sum()))
    # in-sample on 1-20
    m2=(t>=1)&(t<20); r2=ym[m2]-y[m2]; r2-=r2.mean()
    print("1-20 from rest", np.sqrt(np.mean(r2**2))/np.sqrt(np.mean((ym[m2]-ym[m2].mean())**2))*100)

for name in sys.argv[1:]:
    if name == "residual":
        residual()
        continue
    st, kp = C[name]; run(name, st, kp)
