"""The comedi rig without a board: its channel-map parser and map checks, the sensor / actuator
scaling, the encoder wrap-around, comedilib's own conversion on a synthetic range and a
calibration polynomial, the outputs zeroed by safe(), and `--rig comedi` failing with a clear
message when there is no board (or no comedilib)."""
from __future__ import annotations

import json
import math
import shutil
import subprocess
from pathlib import Path

import pytest

from telemicro_runtime.contract_c import write_contract_header

from telemicro_design.design import load_design
from telemicro_runtime.rigconfig import RigConfigError, rig_options

ROOT = Path(__file__).resolve().parents[1]
C = ROOT / "telemicro_runtime" / "c"
HAVE_COMEDI = Path("/usr/include/comedilib.h").is_file()
pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")
needs_comedi = pytest.mark.skipif(not HAVE_COMEDI, reason="needs comedilib (apt-get install libcomedi-dev)")

STUB = "#ifndef TM_DESIGN_H\n#define TM_DESIGN_H\n#endif\n"

DRIVER = r"""
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "tm_rig.h"
#if TM_HAVE_COMEDI
#include <comedilib.h>
#endif
const char *const tm_meas_names[TM_N_MEAS] = TM_MEAS_NAMES;
extern const tm_rig_ops tm_rig_comedi_ops;
/* the backend's pure helpers (tm_rig_comedi.c) */
typedef struct { int used; unsigned subdev, chan, range, aref; double gain, offset; } tm_comedi_chan;
typedef struct { char device[128]; tm_comedi_chan ai[TM_N_MEAS]; tm_comedi_chan ao[TM_N_OUT]; int enc_used;
                 unsigned enc_subdev, enc_chan; double enc_counts_per_rev; } tm_comedi_map;
void tm_comedi_map_init(tm_comedi_map *m);
int tm_comedi_parse_option(tm_comedi_map *m, const char *opt, char *err, size_t errlen);
int tm_comedi_check_map(const tm_comedi_map *m, char *err, size_t errlen);
double tm_comedi_sensor_value(const tm_comedi_chan *c, double board_volts);
double tm_comedi_board_volts(const tm_comedi_chan *c, double actuator_volts, double lo, double hi);
double tm_comedi_encoder_angle(uint32_t counts, uint32_t counts0, double counts_per_rev);
#if TM_HAVE_COMEDI
typedef struct { int poly_ok; comedi_polynomial_t poly; comedi_range range; lsampl_t maxdata; const char *source; } tm_comedi_conv;
double tm_comedi_to_volts(const tm_comedi_conv *cv, lsampl_t raw);
lsampl_t tm_comedi_from_volts(const tm_comedi_conv *cv, double volts);
#endif

int main(int argc, char **argv)
{
    char err[512];
    if (strcmp(argv[1], "parse") == 0) {       /* parse OPT... -> one line per option, then the map check */
        tm_comedi_map m;
        tm_comedi_map_init(&m);
        for (int i = 2; i < argc; i++)
            printf("%s\n", tm_comedi_parse_option(&m, argv[i], err, sizeof err) == 0 ? "ok" : err);
        printf("%s\n", tm_comedi_check_map(&m, err, sizeof err) == 0 ? "map ok" : err);
        printf("{\"device\": \"%s\", \"q2\": [%u, %u, %u, %u, %.17g, %.17g], \"slave\": [%u, %u, %u, %u, %.17g], "
               "\"enc\": [%d, %u, %u, %.17g]}\n", m.device, m.ai[1].subdev, m.ai[1].chan, m.ai[1].range, m.ai[1].aref,
               m.ai[1].gain, m.ai[1].offset, m.ao[1].subdev, m.ao[1].chan, m.ao[1].range, m.ao[1].aref, m.ao[1].gain,
               m.enc_used, m.enc_subdev, m.enc_chan, m.enc_counts_per_rev);
        return 0;
    }
    if (strcmp(argv[1], "scale") == 0) {
        tm_comedi_chan q2 = {1, 0, 0, 0, 2, 1e-5, -5e-6}, slave = {1, 1, 1, 0, 0, 15.0, 0};
        printf("{\"q2_at_2V\": %.17g, \"slave_100V\": %.17g, \"slave_300V\": %.17g, \"slave_nan\": %.17g, "
               "\"enc_quarter\": %.17g, \"enc_wrap\": %.17g, \"enc_back\": %.17g}\n",
               tm_comedi_sensor_value(&q2, 2.0), tm_comedi_board_volts(&slave, 100.0, -10, 10),
               tm_comedi_board_volts(&slave, 300.0, -10, 10), tm_comedi_board_volts(&slave, 0.0 / 0.0 * 0 + __builtin_nan(""), -10, 10),
               tm_comedi_encoder_angle(500, 0, 2000), tm_comedi_encoder_angle(5u, 4294967291u, 2000),
               tm_comedi_encoder_angle(4294967291u, 5u, 2000));
        return 0;
    }
#if TM_HAVE_COMEDI
    if (strcmp(argv[1], "conv") == 0) {       /* comedilib's conversion on a synthetic 16-bit +-10 V range */
        tm_comedi_conv lin = {0};
        lin.range.min = -10.0;
        lin.range.max = 10.0;
        lin.range.unit = UNIT_volt;
        lin.maxdata = 65535;
        tm_comedi_conv cal_in = lin, cal_out = lin;  /* calibration polynomials, as softcal/hardcal give them */
        cal_in.poly_ok = 1;                          /* to physical: v = 0.01 + 1e-3 * (raw - 32768) */
        cal_in.poly.order = 1;
        cal_in.poly.expansion_origin = 32768;
        cal_in.poly.coefficients[0] = 0.01;
        cal_in.poly.coefficients[1] = 1e-3;
        cal_out.poly_ok = 1;                         /* from physical: raw = 32768 + 1000 * (v - 0.01) */
        cal_out.poly.order = 1;
        cal_out.poly.expansion_origin = 0.01;
        cal_out.poly.coefficients[0] = 32768;
        cal_out.poly.coefficients[1] = 1000;
        printf("{\"lin_0\": %.17g, \"lin_max\": %.17g, \"lin_mid\": %.17g, \"lin_from_0V\": %u, \"lin_from_20V\": %u, "
               "\"cal_32768\": %.17g, \"cal_from_0V\": %u, \"cal_from_99V\": %u, \"cal_from_m99V\": %u}\n",
               tm_comedi_to_volts(&lin, 0), tm_comedi_to_volts(&lin, 65535), tm_comedi_to_volts(&lin, 32768),
               tm_comedi_from_volts(&lin, 0.0), tm_comedi_from_volts(&lin, 20.0), tm_comedi_to_volts(&cal_in, 32768),
               tm_comedi_from_volts(&cal_out, 0.0), tm_comedi_from_volts(&cal_out, 99.0),
               tm_comedi_from_volts(&cal_out, -99.0));
        return 0;
    }
#endif
    if (strcmp(argv[1], "open") == 0) {       /* open OPT... -> the message, and outputs after safe() */
        tm_rig rig = {&tm_rig_comedi_ops, NULL, 1e-4, {3.0, 4.0}};
        int rc = rig.ops->open(&rig, argc - 2, argv + 2, err, sizeof err);
        rig.ops->safe(&rig);
        rig.ops->close(&rig);
        printf("%d|%s|%g|%g\n", rc, rc ? err : "", rig.last_out[0], rig.last_out[1]);
        return 0;
    }
    return 2;
}
"""


def _build(tmp_path_factory, with_comedi: bool) -> Path:
    d = tmp_path_factory.mktemp("comedi_on" if with_comedi else "comedi_off")
    (d / "tm_design.h").write_text(STUB)
    write_contract_header(d)
    (d / "drv.c").write_text(DRIVER)
    exe = d / "drv"
    cmd = ["gcc", "-std=c11", "-D_GNU_SOURCE", "-O2", "-Wall", "-Wextra", "-Werror", "-Wno-div-by-zero",
           f"-I{d}", f"-I{C}", str(d / "drv.c"), str(C / "tm_rig_comedi.c"), "-o", str(exe), "-lm"]
    if with_comedi:
        cmd[1:1] = ["-DTM_HAVE_COMEDI=1"]
        cmd.append("-lcomedi")
    p = subprocess.run(cmd, capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    return exe


@pytest.fixture(scope="module")
def plain(tmp_path_factory):
    return _build(tmp_path_factory, False)


@pytest.fixture(scope="module")
def withlib(tmp_path_factory):
    if not HAVE_COMEDI:
        pytest.skip("needs comedilib (apt-get install libcomedi-dev)")
    return _build(tmp_path_factory, True)


def drv(exe, *args) -> list[str]:
    p = subprocess.run([str(exe), *args], capture_output=True, text=True, timeout=30)
    assert p.returncode == 0, p.stderr
    return p.stdout.splitlines()


FULL_MAP = ["device=/dev/comedi3", "enc.theta=2/0/2000", "ai.q2=0/1/0/diff/1e-5/-5e-6", "ai.F1=0/2/1/ground/2.0",
            "ai.F2=0/3/1/common", "ao.master=1/0/0/ground/2.4", "ao.slave=1/1/1/other/15"]


def test_a_full_channel_map_is_parsed_into_its_numbers(plain):
    out = drv(plain, "parse", *FULL_MAP)
    assert out[:-2] == ["ok"] * len(FULL_MAP) and out[-2] == "map ok"
    m = json.loads(out[-1])
    assert m == {"device": "/dev/comedi3", "q2": [0, 1, 0, 2, 1e-5, -5e-6], "slave": [1, 1, 1, 3, 15.0],
                 "enc": [1, 2, 0, 2000.0]}


@pytest.mark.parametrize("opt, message", [
    ("ai.q2=0/1/0", r"comedi rig: ai\.q2=0/1/0: expected SUBDEV/CHAN/RANGE/AREF\[/GAIN\[/OFFSET\]\]"),
    ("ai.q2=0/1/0/floating", r"unknown aref 'floating': use ground, common, diff or other"),
    ("ai.q2=0/1/0/diff/0", r"nonzero finite gain"),
    ("ai.q2=0/-1/0/diff", r"expected SUBDEV/CHAN/RANGE/AREF"),
    ("ao.slave=1/1/0/ground/15/3", r"ao\.slave=1/1/0/ground/15/3: expected SUBDEV/CHAN/RANGE/AREF\[/GAIN\]"),
    ("ai.F3=0/1/0/diff", r"unknown input 'F3': use ai\.theta, ai\.q2, ai\.F1 or ai\.F2"),
    ("ao.both=1/0/0/ground", r"unknown output 'both': use ao\.master or ao\.slave"),
    ("enc.theta=2/0/0", r"enc\.theta=2/0/0: expected SUBDEV/CHAN/COUNTS_PER_REV"),
    ("speed=fast", r"unknown option 'speed=fast': the comedi rig takes device"),
])
def test_bad_channel_entries_name_the_entry_and_the_fix(plain, opt, message):
    import re
    assert re.search(message, drv(plain, "parse", opt)[0])


@pytest.mark.parametrize("drop, message", [
    ("enc.theta", "no source for theta: give enc.theta=SUBDEV/CHAN/COUNTS_PER_REV (or ai.theta=...) in the "
                  "design's [runtime] comedi map"),
    ("ai.F2", "no channel for F2: give ai.F2=SUBDEV/CHAN/RANGE/AREF[/GAIN[/OFFSET]]"),
    ("ao.master", "no channel for the master output: give ao.master=SUBDEV/CHAN/RANGE/AREF[/GAIN]"),
])
def test_incomplete_maps_are_refused(plain, drop, message):
    opts = [o for o in FULL_MAP if not o.startswith(drop)]
    assert drv(plain, "parse", *opts)[-2] == f"comedi rig: {message}"
    both = drv(plain, "parse", *FULL_MAP, "ai.theta=0/4/0/diff")[-2]
    assert both == "comedi rig: theta has two sources (ai.theta and enc.theta): keep one"


def test_scaling_clamping_and_encoder_wrap(plain):
    s = json.loads(drv(plain, "scale")[0])
    assert s["q2_at_2V"] == 1e-5 * 2 - 5e-6
    assert s["slave_100V"] == 100 / 15 and s["slave_300V"] == 10.0 and s["slave_nan"] == 0.0
    assert s["enc_quarter"] == math.pi / 2
    assert math.isclose(s["enc_wrap"], 2 * math.pi * 10 / 2000) and math.isclose(s["enc_back"], -2 * math.pi * 10 / 2000)


def test_without_comedilib_the_rig_says_how_to_get_it(plain):
    rc, msg, o0, o1 = drv(plain, "open", *FULL_MAP)[0].split("|")
    assert rc == "-1"
    assert msg == ("comedi rig: this program was built without comedilib: install it (Debian: apt-get install "
                   "libcomedi-dev, or `make deps`) and rebuild (telemicro-runtime build DIR)")
    assert (o0, o1) == ("0", "0")  # safe() zeroed the recorded outputs anyway


@needs_comedi
def test_comedilib_conversion_on_a_synthetic_range_and_polynomial(withlib):
    c = json.loads(drv(withlib, "conv")[0].replace("nan", "NaN"))
    # a code at either rail reads NaN (comedilib's out-of-range behaviour): the loop latches on it
    assert math.isnan(c["lin_0"]) and math.isnan(c["lin_max"])
    assert math.isclose(c["lin_mid"], 20 / 65535 * 0.5, rel_tol=1e-9)
    assert c["lin_from_0V"] == 32768 and c["lin_from_20V"] == 65535      # clamped to +10 V
    assert c["cal_32768"] == 0.01
    assert c["cal_from_0V"] == 32758                                     # 32768 + 1000 * (0 - 0.01)
    assert c["cal_from_99V"] == 32768 + 9990 and c["cal_from_m99V"] == 32768 - 10010  # clamped to +-10 V


@needs_comedi
def test_no_board_fails_at_open_with_a_clear_message(withlib):
    rc, msg, o0, o1 = drv(withlib, "open", *FULL_MAP)[0].split("|")
    assert rc == "-1"
    assert msg.startswith("comedi rig: cannot open /dev/comedi3: ")
    assert msg.endswith("is the board configured (comedi_config) and the device readable by this user? "
                        "set device=/dev/comediN to use another")
    assert (o0, o1) == ("0", "0")
    # an incomplete map is reported before the device is touched
    rc, msg, _, _ = drv(withlib, "open", "device=/dev/comedi3")[0].split("|")
    assert msg == "comedi rig: no source for theta: give enc.theta=SUBDEV/CHAN/COUNTS_PER_REV (or ai.theta=...) in " \
                  "the design's [runtime] comedi map"


def test_rig_options_come_from_the_design_runtime_section():
    from telemicro_design.design import DesignError

    d = load_design(ROOT / "data" / "designs" / "corrected_table_iv.toml")
    assert rig_options(d, "sim") == []
    assert rig_options(d, "udp") == ["auth=auto", "host=127.0.0.1", "port=47000", "bind=127.0.0.1", "silence=3",
                                     "late=1", "stuck=2000", "wait_us=50"]
    keyed = d.replace(runtime={"udp_key_file": "link.key", "udp_auth": "on"})
    assert rig_options(keyed, "udp")[:2] == ["auth=on", f"key_file={d.path.parent / 'link.key'}"]
    with pytest.raises(DesignError, match=r"\[runtime\] key 'udp_auth' = 'maybe': expected \"auto\", \"on\" or \"off\""):
        d.replace(runtime={"udp_auth": "maybe"})
    d2 = d.replace(runtime={"comedi_channels": FULL_MAP[1:], "comedi_device": "/dev/comedi1", "udp_silence": 5})
    assert rig_options(d2, "comedi") == ["device=/dev/comedi1", *FULL_MAP[1:]]
    assert "silence=5" in rig_options(d2, "udp")
    with pytest.raises(RigConfigError, match=r"comedi_channels entry 'ai.F9=0/1/0/diff': expected KEY=VALUE with KEY "
                                             r"one of ai.theta"):
        rig_options(d.replace(runtime={"comedi_channels": ["ai.F9=0/1/0/diff"]}), "comedi")
    with pytest.raises(DesignError, match=r"\[runtime\] key 'udp_port' = 70000: expected a port in \[1, 65535\]"):
        d.replace(runtime={"udp_port": 70000})  # refused when the design is read, before any rig option
