"""Every public function documents its parameters (numpydoc), with units where physical; one
equation-reference format.

In the style of python-control's ``docstrings_test.py``: walk every module of the packages, take
what ``__all__`` exports (functions, classes and their public methods) and compare the signature
with the numpydoc ``Parameters`` / ``Other Parameters`` (or, for data classes, ``Attributes``)
section.  A parameter that is a physical quantity (:data:`PHYSICAL`) must give its unit in
brackets, e.g. ``Ts : float`` / ``Sample time [s].``.
"""
import importlib
import inspect
import pkgutil
import re
from pathlib import Path

from telemicro_contract.parameters import SPECS

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("telemicro_contract", "telemicro_id", "telemicro_design", "telemicro_runtime", "telemicro_demo")
#: Rewritten under issue 16 (identification) at the same time as this test was written; they are
#: held to it once that rewrite lands (remove them from here then).
EXEMPT: set = set()
#: Parameter names that are physical quantities: their entry must name the unit, "[...]".
PHYSICAL = ({n for spec in SPECS.values() for n in spec} - {"a", "k"}) | {
    "Ts", "sample_time", "duration", "timeout", "t_step", "amplitude", "frequency", "noise", "cutoff",
    "cutoff_hz", "stroke", "master_range", "theta0", "q20", "time_s", "Q1dot", "q2dot", "T_L", "T_E",
    "M1", "B1", "xdot", "f_o", "M_f", "V", "gamma", "delta_v", "epsilon", "Kv", "Kp", "M_E", "k_p", "v_max",
    "horizon", "qd", "z", "v", "dpi", "voltage", "resolution"}
_SECTION = re.compile(r"^(?:Parameters|Other Parameters|Attributes)\n-+\n(.*?)(?=^\S[^\n]*\n-+\n|\Z)", re.S | re.M)

def documented(doc: str) -> dict:
    """``{name: entry text}`` of the parameter-like sections of a numpydoc docstring."""
    out, name = {}, None
    for sec in _SECTION.finditer(inspect.cleandoc(doc or "")):
        for line in sec.group(1).splitlines():
            if line and not line[0].isspace():
                names = [n.strip().lstrip("*") for n in line.split(" : ")[0].split(",")]
                for name in names:
                    out[name] = line
                last = names
            elif line.strip() and name is not None:
                for n in last:
                    out[n] += " " + line.strip()
    return out

def _public():
    for pkg in PACKAGES:
        mod = importlib.import_module(pkg)
        for info in pkgutil.walk_packages(mod.__path__, pkg + "."):
            if info.name.endswith("__main__"):
                continue
            m = importlib.import_module(info.name)
            for name in getattr(m, "__all__", []):
                obj = getattr(m, name)
                if getattr(obj, "__module__", None) != m.__name__:
                    continue
                if inspect.isfunction(obj):
                    yield m.__name__, name, obj, obj.__doc__
                elif inspect.isclass(obj):
                    if "__init__" in vars(obj):
                        yield m.__name__, name, obj.__init__, (obj.__doc__ or "") + "\n" + (obj.__init__.__doc__ or "")
                    for mn, meth in vars(obj).items():
                        if not mn.startswith("_") and inspect.isfunction(meth):
                            yield m.__name__, f"{name}.{mn}", meth, meth.__doc__

PUBLIC = list(_public())

def test_the_walk_finds_the_packages():
    modules = {m for m, *_ in PUBLIC}
    assert len(PUBLIC) > 200 and {"telemicro_contract.conditions", "telemicro_design.passivity.checks",
                                  "telemicro_runtime.codegen", "telemicro_demo.demo"} <= modules

def test_every_public_function_documents_its_parameters():
    missing = []
    for mod, name, fn, doc in PUBLIC:
        if mod in EXEMPT:
            continue
        params = [p.name for p in inspect.signature(fn).parameters.values() if p.name not in ("self", "cls")]
        docd = documented(doc)
        miss = [p for p in params if p not in docd]
        if miss:
            missing.append(f"{mod}.{name}: {miss}")
    assert not missing, "undocumented parameters:\n" + "\n".join(missing)

def test_physical_parameters_give_their_unit():
    bare = []
    for mod, name, fn, doc in PUBLIC:
        if mod in EXEMPT:
            continue
        docd = documented(doc)
        for p in inspect.signature(fn).parameters:
            entry = docd.get(p, "")
            if p in PHYSICAL and entry and "Function" not in entry.split(" : ")[-1][:40] \
                    and not re.search(r"\[[^\]]+\]", entry):
                bare.append(f"{mod}.{name}({p}): {docd[p]!r}")
    assert not bare, "physical parameters without a unit in [brackets]:\n" + "\n".join(bare)

def test_documented_parses_numpydoc():
    d = documented("""Summary.

    Parameters
    ----------
    lhs, rhs : float
        The two sides [N],
        continued.
    *args
        More.

    Returns
    -------
    x : float
    """)
    assert set(d) == {"lhs", "rhs", "args"} and "[N]" in d["lhs"] and "continued" in d["rhs"]

#: Equation references not in the one format "eq. (10)" / "eqs. (5)-(6)".
BAD_EQ = re.compile(r"\b[Ee]qs?\.?[ \t]*\d|\b[Ee]qs[ \t]*\(|\b[Ee]q[ \t]+\(")

def test_one_equation_reference_format():
    files = [p for pat in ("telemicro_*/**/*.py", "telemicro_*/**/*.[ch]", "docs/*.md", "README.md", "tests/*.py",
                           "benchmarks/*.py", "notebooks/*.py", "data/**/*.toml", "telemicro_id/presets/*.toml")
             for p in ROOT.glob(pat)]
    bad = []
    for p in files:
        rel = str(p.relative_to(ROOT))
        if rel.removesuffix(".py").replace("/", ".") in EXEMPT or p.name == "test_docstrings.py":
            continue
        for i, line in enumerate(p.read_text().splitlines(), 1):
            if BAD_EQ.search(line):
                bad.append(f"{rel}:{i}: {line.strip()}")
    assert len(files) > 80 and not bad, "write equations as 'eq. (10)' or 'eqs. (5)-(6)':\n" + "\n".join(bad)
