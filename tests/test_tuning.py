"""Safe online tuning: the Python gate signs only updates whose candidate design passes every
check; the C receiver (tm_tuning.c, run here by a small loop driver that calls the loop hook
tm_tuning_poll once per 100 us cycle) applies them atomically at a cycle boundary and refuses
unsigned, replayed, other-session and malformed ones, leaving the running gains untouched."""
from __future__ import annotations

import hashlib
import hmac
import json
import shutil
import socket
import struct
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from telemicro_runtime.contract_c import write_contract_header

from telemicro_design.controller import controller_parameters
from telemicro_design.design import load_design, save_design
from telemicro_runtime import tuning as tn
from telemicro_runtime.seal import design_digest

ROOT = Path(__file__).resolve().parents[1]
C = ROOT / "telemicro_runtime" / "c"
# wall-clock sensitive (real-time loop, deadlines, timeouts): `make test` runs it alone after the parallel phase
pytestmark = [pytest.mark.timing, pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")]

DRIVER = r"""
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include "tm_tuning.h"
/* usage: drv PAR_FILE KEY_FILE SECONDS PORT_FILE DESIGN_SHA256 -> JSON: events, final par, counters.
 * Stops early when PORT_FILE.stop exists (looked at every 1000 cycles). */
int main(int argc, char **argv)
{
    if (argc != 6 || strlen(argv[5]) != 64)
        return 2;
    uint8_t design[32];
    for (int i = 0; i < 32; i++)
        sscanf(argv[5] + 2 * i, "%2hhx", &design[i]);
    static double par[64];
    int n = 0;
    FILE *f = fopen(argv[1], "r");
    while (n < 64 && fscanf(f, "%lf", &par[n]) == 1)
        n++;
    fclose(f);
    uint8_t key[256];
    char err[256];
    int kl = tm_tuning_read_key(argv[2], key, sizeof key, err, sizeof err);
    if (kl < 0) {
        fprintf(stderr, "%s\n", err);
        return 1;
    }
    tm_tuning_config cfg = {"127.0.0.1", 0, key, (size_t)kl, n, par, NULL, NULL, 500, design, NULL, NULL, NULL};
    tm_tuning *t = tm_tuning_open(&cfg, err, sizeof err);
    if (t == NULL) {
        fprintf(stderr, "%s\n", err);
        return 1;
    }
    char tmp[600];
    snprintf(tmp, sizeof tmp, "%s.tmp", argv[4]);  /* whole file or none: the test polls for it */
    f = fopen(tmp, "w");
    fprintf(f, "%d\n", tm_tuning_port(t));
    fclose(f);
    rename(tmp, argv[4]);
    long long cycles = (long long)(atof(argv[3]) / 1e-4), events[16];
    int n_ev = 0;
    struct timespec next;
    clock_gettime(CLOCK_MONOTONIC, &next);
    char stop[600];
    snprintf(stop, sizeof stop, "%s.stop", argv[4]);
    for (long long c = 0; c < cycles; c++) {
        if (c % 1000 == 0) {
            FILE *s = fopen(stop, "r");
            if (s != NULL) {
                fclose(s);
                break;
            }
        }
        if (tm_tuning_poll(t, par, c) && n_ev < 16)   /* the loop hook, at the cycle boundary */
            events[n_ev++] = c;
        next.tv_nsec += 100000;
        if (next.tv_nsec >= 1000000000L) {
            next.tv_nsec -= 1000000000L;
            next.tv_sec++;
        }
        clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &next, NULL);
    }
    printf("{\"events\": [");
    for (int i = 0; i < n_ev; i++)
        printf("%s%lld", i ? ", " : "", events[i]);
    printf("], \"par\": [");
    for (int i = 0; i < n; i++)
        printf("%s%.17g", i ? ", " : "", par[i]);
    printf("], \"tuning\": ");
    tm_tuning_json(stdout, t);
    printf("}\n");
    tm_tuning_close(t);
    return 0;
}
"""


@pytest.fixture(scope="module", params=["plain", "tsan"])
def driver(tmp_path_factory, request):
    """The loop driver, also built with ThreadSanitizer: the receiver thread and the loop share
    only the mailbox, and TSan reports any access outside it (the run then fails)."""
    d = tmp_path_factory.mktemp("tune")
    (d / "drv.c").write_text(DRIVER)
    write_contract_header(d)
    exe = d / "drv"
    san = ["-fsanitize=thread", "-g"] if request.param == "tsan" else []
    p = subprocess.run(["gcc", "-std=c11", "-D_GNU_SOURCE", "-O2", *san, "-Wall", "-Wextra", "-Werror", f"-I{d}", f"-I{C}",
                        str(d / "drv.c"), str(C / "tm_tuning.c"), str(C / "tm_packet.c"),
                        str(C / "tm_packet_auth.c"), "-o", str(exe),
                        "-lcrypto", "-lz", "-lpthread"], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    return exe


@pytest.fixture()
def rig(driver, tmp_path):
    """A design with a key file, and the loop driver running its parameters (until finish())."""
    yield from _rig(driver, tmp_path, ROOT / "data" / "designs" / "corrected_table_iv.toml")


def _rig(driver, tmp_path, design_file):
    key = tmp_path / "tuning.key"
    key.write_text("00112233445566778899aabbccddeeff" * 2 + "\n")
    key.chmod(0o600)  # a key readable by others is refused
    base = load_design(design_file)
    path = save_design(base.replace(runtime={"tuning_key_file": "tuning.key"}), tmp_path / "design.toml")
    design = load_design(path)
    par0 = controller_parameters(design)
    (tmp_path / "par.txt").write_text("\n".join(repr(float(v)) for v in par0))
    port_file = tmp_path / "port"
    proc = subprocess.Popen([str(driver), str(tmp_path / "par.txt"), str(key), "20", str(port_file),
                             design_digest(design, False)[0]],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={"PATH": "/usr/bin:/bin", "TSAN_OPTIONS": "halt_on_error=1 exitcode=66"})
    t_end = time.monotonic() + 5
    while not port_file.is_file() and time.monotonic() < t_end:
        time.sleep(0.01)
    port = int(port_file.read_text())

    def finish() -> dict:
        (tmp_path / "port.stop").write_text("")
        out, err = proc.communicate(timeout=15)
        assert proc.returncode == 0 and "ThreadSanitizer" not in err, err
        return json.loads(out)
    yield {"path": path, "design": design, "par0": par0, "port": port, "key": bytes.fromhex(key.read_text().strip()),
           "finish": finish}
    if proc.poll() is None:
        proc.kill()
        proc.wait()


@pytest.fixture()
def family_rig(driver, tmp_path):
    """The same for a slave family member (docs/model_family.md): 56 parameters, more than one packet holds."""
    yield from _rig(driver, tmp_path, ROOT / "data" / "designs" / "family_example.toml")


def test_a_family_member_is_tuned_by_its_tunable_entries(family_rig):
    design = family_rig["design"]
    assert len(family_rig["par0"]) == 56 > tn.MAX_ENTRIES
    new_kv = design.controller["Kv"] * 1.05
    res = tn.tune(family_rig["path"], {"Kv": new_kv}, port=family_rig["port"])
    n = len(tn.tunable_parameters(design))
    assert res.reply["reason"] == "accepted" and res.reply["text"] == f"applied {n} entries (1 changed) at cycle {res.applied_cycle}"
    final = np.array(family_rig["finish"]()["par"])
    expected = np.array(controller_parameters(tn.candidate_design(design, {"Kv": new_kv})))
    np.testing.assert_array_equal(final, expected)  # every entry, the member's believed values included


def test_gated_update_is_applied_at_a_cycle_boundary_and_the_rest_is_refused(rig):
    design, port, key = rig["design"], rig["port"], rig["key"]
    new_kp = design.controller["Kp"] * 1.1
    res = tn.tune(rig["path"], {"Kp": new_kp}, port=port)
    assert res.reply["reason"] == "accepted" and res.applied_cycle > 0
    assert res.reply["text"] == f"applied 43 entries (1 changed) at cycle {res.applied_cycle}"

    # Table IV's delta_v = 5 violates (43): refused by the gate, never sent
    with pytest.raises(tn.TuningRejected, match=r"fails the deployment gate \(checks delta_v .*nothing was sent") as exc:
        tn.tune(rig["path"], {"delta_v": 5.0}, port=port)
    assert exc.value.failed and all(f.startswith("delta_v") for f in exc.value.failed)

    with tn.TuningClient(port, key, timeout=0.5) as cl:
        session = cl.session()
        assert cl.loop_design == design_digest(design, False)[0]
        sha = bytes.fromhex(cl.loop_design)
        # an update computed from another design (issue 12: it used to be applied)
        rep = cl._exchange(tn.encode_update(controller_parameters(design), session=session, seq=time.time_ns(),
                                            key=key, design_sha256=bytes(32)), None)
        assert rep["reason"] == "other design" and "tune with the design the loop was generated from" in rep["text"]
        other = load_design(save_design(design.replace(sample_time=5e-5), rig["path"].with_name("other.toml")))
        assert controller_parameters(other)[0] == 5e-5
        rep = cl._exchange(tn.encode_update(controller_parameters(other), session=session, seq=time.time_ns(),
                                            key=key, design_sha256=bytes.fromhex(design_digest(other, False)[0])), None)
        assert rep["reason"] == "other design"
        with pytest.raises(tn.TuningError, match=r"the loop at 127.0.0.1:\d+ runs design [0-9a-f]{16}\.\.\., not .*other"
                                                 r".toml \([0-9a-f]{16}\.\.\.\): tune with the design the loop was"):
            tn.tune(rig["path"].with_name("other.toml"), {"Kp": design.controller["Kp"]}, port=port)
        bad_par = list(controller_parameters(tn.candidate_design(design, {"Kv": 1.0})))
        # a replay of a signed packet: refused, with the reason
        pkt = tn.encode_update(bad_par, session=session, seq=5, key=key, design_sha256=sha)
        rep = cl._exchange(pkt, 5)
        assert rep["reason"] == "replayed" and "not above the last accepted" in rep["text"]
        assert "the running gains are unchanged" in rep["text"]
        # another run's session
        rep = cl._exchange(tn.encode_update(bad_par, session=session ^ 1, seq=time.time_ns(), key=key, design_sha256=sha), None)
        assert rep["reason"] == "wrong session"
        # a non-finite value, correctly signed (encode_update refuses to sign one: build it by hand)
        raw = bytearray(tn.encode_update(bad_par, session=session, seq=time.time_ns(), key=key, design_sha256=sha))
        struct.pack_into("<d", raw, 64 + 16 * 3 + 8, float("nan"))
        raw[832:] = hmac.new(key, bytes(raw[:832]), hashlib.sha256).digest()
        rep = cl._exchange(bytes(raw), None)
        assert rep["reason"] == "not finite" and "par[3] = nan is not finite" in rep["text"]
        # an index outside the vector
        rep = cl._exchange(tn.encode_update([1.0], session=session, seq=time.time_ns(), key=key, indices=[43], design_sha256=sha), None)
        assert rep["reason"] == "bad index" and "index 43 outside the 43 parameters" in rep["text"]
        # forged (changed after signing) and wrongly keyed packets get no answer at all
        forged = bytearray(tn.encode_update(bad_par, session=session, seq=time.time_ns(), key=key, design_sha256=sha))
        forged[72] ^= 1  # the first value: only the signature can tell
        with pytest.raises(tn.TuningError, match="no reply from the loop at 127.0.0.1"):
            cl._exchange(bytes(forged), None)
        with pytest.raises(tn.TuningError, match="no reply from the loop"):
            cl._exchange(tn.encode_update(bad_par, session=session, seq=time.time_ns(), key=b"k" * 32, design_sha256=sha), None)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.sendto(b"TMTU\x01\x01" + bytes(10), ("127.0.0.1", port))   # short
            s.sendto(bytes(tn.PACKET_SIZE + 1), ("127.0.0.1", port))     # oversized
    out = rig["finish"]()
    # exactly one update reached the controller, and it is the gated candidate, bit for bit
    assert len(out["events"]) == 1 and out["events"][0] == res.applied_cycle
    want = controller_parameters(tn.candidate_design(design, {"Kp": new_kp}))
    np.testing.assert_array_equal(out["par"], want)
    assert np.count_nonzero(np.asarray(out["par"]) != rig["par0"]) >= 1
    t = out["tuning"]
    assert t["applied"] == 1 and t["last_applied_cycle"] == res.applied_cycle
    assert t["rejected"] == {"short": 1, "oversized": 1, "bad magic": 0, "wrong version": 0, "wrong type": 0,
                             "bad entry count": 0, "reserved not zero": 0, "bad signature": 2, "wrong session": 1,
                             "replayed": 1, "bad index": 1, "not finite": 1, "outside box": 0, "loop busy": 0,
                             "other design": 2, "adds energy": 0}


def test_untunable_keys_and_missing_keys_are_named(rig, tmp_path):
    with pytest.raises(tn.TuningError, match=r"'k_f' cannot be tuned online: use a \[controller\] key"):
        tn.candidate_design(rig["design"], {"k_f": 2.0})
    with pytest.raises(tn.TuningError, match=r"the candidate design is not valid: .*\[controller\] key 'Kp' must be > 0"):
        tn.candidate_design(rig["design"], {"Kp": -1.0})
    no_key = save_design(rig["design"].replace(runtime={"tuning_key_file": ""}), tmp_path / "nokey.toml")
    with pytest.raises(tn.TuningError, match=r"tuning_key_file is not set: create a key with `openssl rand -hex 32"):
        tn.tune(no_key, {"Kp": rig["design"].controller["Kp"]}, port=rig["port"])
    assert tn.main([str(rig["path"]), "--set", "Kp=abc"]) == 2
    rig["finish"]()


def test_cli_applies_and_reports_the_cycle(rig, capsys):
    kp = rig["design"].controller["Kp"] * 0.9
    assert tn.main([str(rig["path"]), "--set", f"Kp={kp!r}", "--port", str(rig["port"]), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["reply"]["reason"] == "accepted" and out["applied_cycle"] > 0 and out["checks_passed"] > 0
    assert tn.main([str(rig["path"]), "--set", "delta_v=5", "--port", str(rig["port"])]) == 1
    assert "fails the deployment gate" in capsys.readouterr().err
    res = rig["finish"]()
    assert res["events"] == [out["applied_cycle"]]
