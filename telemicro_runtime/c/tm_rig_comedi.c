/* The `comedi` rig: a Linux DAQ board through comedilib (Debian libcomedi-dev).
 *
 * Channel map (--rig-opt KEY=VALUE; `telemicro_runtime.rigconfig.rig_options` writes them from
 * the design's [runtime] section):
 *   device=/dev/comedi0
 *   ai.NAME=SUBDEV/CHAN/RANGE/AREF[/GAIN[/OFFSET]]   analog input for NAME in theta q2 F1 F2:
 *                                   NAME = GAIN * (volts at the board) + OFFSET  (GAIN in m/V,
 *                                   N/V or rad/V; default 1, 0)
 *   enc.theta=SUBDEV/CHAN/COUNTS_PER_REV             the master encoder on a counter subdevice:
 *                                   theta = 2 pi * (counts - counts at open) / COUNTS_PER_REV
 *   ao.NAME=SUBDEV/CHAN/RANGE/AREF[/GAIN]            analog output for NAME in master slave:
 *                                   board volts = command volts / GAIN (the amplifier's gain)
 *   AREF is ground, common, diff or other.  theta needs ai.theta or enc.theta; q2, F1, F2 an
 *   ai.*; master and slave an ao.*.
 *
 * Conversion: the board's own calibration where it has one (comedi_get_softcal_converter with
 * the default calibration file for SDF_SOFT_CALIBRATED subdevices, else
 * comedi_get_hardcal_converter), else comedi_to_phys / comedi_from_phys on the range table.
 * Output voltages are clamped to the output range before conversion.  comedilib reads a code at
 * either end of an input range as NaN (its default out-of-range behaviour), so a saturated ADC
 * latches the loop's safe state through the NaN check instead of passing a clipped value.
 *
 * One cycle = one comedi_do_insnlist for all sensors (read) + one for both outputs (write).
 * A plain DAQ board has no watchdog, so the outputs are zeroed on every exit path we control:
 * open (right after configuring), safe(), close(), and an atexit handler; a SIGKILL or a crash
 * of the machine cannot be covered in software (docs/connect_a_rig.md: use a hardware
 * interlock).
 *
 * Without comedilib (TM_HAVE_COMEDI undefined) the backend still exists and open() fails with
 * the instruction to install libcomedi-dev and rebuild.  The parsing and conversion helpers
 * (tm_comedi_*) are plain functions so that tests check them without a board.
 */
#ifndef _POSIX_C_SOURCE
#define _POSIX_C_SOURCE 200809L
#endif
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "tm_rig.h"

#if TM_HAVE_COMEDI
#include <comedilib.h>
#endif

#define TM_COMEDI_PI 3.14159265358979323846

typedef struct {
    int used;
    unsigned subdev, chan, range, aref;
    double gain, offset;
} tm_comedi_chan;

typedef struct {
    char device[128];
    tm_comedi_chan ai[TM_N_MEAS];
    tm_comedi_chan ao[TM_N_OUT];
    int enc_used;
    unsigned enc_subdev, enc_chan;
    double enc_counts_per_rev;
} tm_comedi_map;

static const char *const out_keys[TM_N_OUT] = {"master", "slave"};
static const char *const aref_names[4] = {"ground", "common", "diff", "other"};

void tm_comedi_map_init(tm_comedi_map *m)
{
    memset(m, 0, sizeof *m);
    snprintf(m->device, sizeof m->device, "/dev/comedi0");
}

static int parse_uint(const char *s, unsigned *out)
{
    char *end;
    unsigned long v = strtoul(s, &end, 10);
    if (end == s || *end != 0 || v > 65535 || s[0] == '-')
        return -1;
    *out = (unsigned)v;
    return 0;
}

static int parse_num(const char *s, double *out)
{
    char *end;
    double v = strtod(s, &end);
    if (end == s || *end != 0 || !isfinite(v))
        return -1;
    *out = v;
    return 0;
}

/* Splits "a/b/c" into at most max fields (in place in buf); returns the count. */
static int split(char *buf, char **fields, int max)
{
    int n = 0;
    char *p = buf;
    while (n < max) {
        fields[n++] = p;
        char *slash = strchr(p, '/');
        if (slash == NULL)
            return n;
        *slash = 0;
        p = slash + 1;
    }
    return max + 1; /* the max-th field ended in '/': more fields than allowed */
}

static int parse_analog(tm_comedi_chan *c, const char *key, const char *val, int max_fields, char *err,
                        size_t errlen)
{
    char buf[160];
    char *f[6];
    if (strlen(val) >= sizeof buf)
        goto bad;
    snprintf(buf, sizeof buf, "%s", val);
    int n = split(buf, f, max_fields);
    if (n < 4 || n > max_fields)
        goto bad;
    if (parse_uint(f[0], &c->subdev) || parse_uint(f[1], &c->chan) || parse_uint(f[2], &c->range))
        goto bad;
    c->aref = 99;
    for (unsigned a = 0; a < 4; a++)
        if (strcmp(f[3], aref_names[a]) == 0)
            c->aref = a;
    if (c->aref == 99) {
        snprintf(err, errlen, "comedi rig: %s=%s: unknown aref '%s': use ground, common, diff or other", key, val,
                 f[3]);
        return -1;
    }
    c->gain = 1.0;
    c->offset = 0.0;
    if (n >= 5 && (parse_num(f[4], &c->gain) || c->gain == 0.0))
        goto bad;
    if (n >= 6 && parse_num(f[5], &c->offset))
        goto bad;
    c->used = 1;
    return 0;
bad:
    snprintf(err, errlen, "comedi rig: %s=%s: expected SUBDEV/CHAN/RANGE/AREF%s (integers, aref ground|common|diff|other, "
             "nonzero finite gain), e.g. %s=0/1/0/diff/1",
             key, val, max_fields == 6 ? "[/GAIN[/OFFSET]]" : "[/GAIN]", key);
    return -1;
}

/* One KEY=VALUE option into the map: 0, or -1 with a message naming the option and the fix. */
int tm_comedi_parse_option(tm_comedi_map *m, const char *opt, char *err, size_t errlen)
{
    const char *eq = strchr(opt, '=');
    if (eq == NULL) {
        snprintf(err, errlen, "comedi rig: option '%s' is not KEY=VALUE", opt);
        return -1;
    }
    char key[32];
    size_t kl = (size_t)(eq - opt);
    if (kl >= sizeof key)
        kl = sizeof key - 1;
    memcpy(key, opt, kl);
    key[kl] = 0;
    const char *val = eq + 1;
    if (strcmp(key, "device") == 0) {
        if (val[0] == 0 || strlen(val) >= sizeof m->device) {
            snprintf(err, errlen, "comedi rig: device=%s: expected a device path such as /dev/comedi0", val);
            return -1;
        }
        snprintf(m->device, sizeof m->device, "%s", val);
        return 0;
    }
    if (strncmp(key, "ai.", 3) == 0) {
        for (int i = 0; i < TM_N_MEAS; i++)
            if (strcmp(key + 3, tm_meas_names[i]) == 0)
                return parse_analog(&m->ai[i], key, val, 6, err, errlen);
        snprintf(err, errlen, "comedi rig: %s: unknown input '%s': use ai.theta, ai.q2, ai.F1 or ai.F2", opt, key + 3);
        return -1;
    }
    if (strncmp(key, "ao.", 3) == 0) {
        for (int i = 0; i < TM_N_OUT; i++)
            if (strcmp(key + 3, out_keys[i]) == 0)
                return parse_analog(&m->ao[i], key, val, 5, err, errlen);
        snprintf(err, errlen, "comedi rig: %s: unknown output '%s': use ao.master or ao.slave", opt, key + 3);
        return -1;
    }
    if (strcmp(key, "enc.theta") == 0) {
        char buf[128];
        char *f[4];
        if (strlen(val) < sizeof buf) {
            snprintf(buf, sizeof buf, "%s", val);
            if (split(buf, f, 3) == 3 && !parse_uint(f[0], &m->enc_subdev) && !parse_uint(f[1], &m->enc_chan) &&
                !parse_num(f[2], &m->enc_counts_per_rev) && m->enc_counts_per_rev > 0) {
                m->enc_used = 1;
                return 0;
            }
        }
        snprintf(err, errlen, "comedi rig: enc.theta=%s: expected SUBDEV/CHAN/COUNTS_PER_REV, e.g. enc.theta=2/0/2000",
                 val);
        return -1;
    }
    snprintf(err, errlen, "comedi rig: unknown option '%s': the comedi rig takes device, ai.{theta,q2,F1,F2}, "
             "enc.theta, ao.{master,slave}", opt);
    return -1;
}

/* Every measurement has a source, every output a channel, theta exactly one source. */
int tm_comedi_check_map(const tm_comedi_map *m, char *err, size_t errlen)
{
    if (m->ai[TM_THETA].used && m->enc_used) {
        snprintf(err, errlen, "comedi rig: theta has two sources (ai.theta and enc.theta): keep one");
        return -1;
    }
    if (!m->ai[TM_THETA].used && !m->enc_used) {
        snprintf(err, errlen, "comedi rig: no source for theta: give enc.theta=SUBDEV/CHAN/COUNTS_PER_REV "
                 "(or ai.theta=...) in the design's [runtime] comedi map");
        return -1;
    }
    for (int i = TM_Q2; i < TM_N_MEAS; i++)
        if (!m->ai[i].used) {
            snprintf(err, errlen, "comedi rig: no channel for %s: give ai.%s=SUBDEV/CHAN/RANGE/AREF[/GAIN[/OFFSET]]",
                     tm_meas_names[i], tm_meas_names[i]);
            return -1;
        }
    for (int i = 0; i < TM_N_OUT; i++)
        if (!m->ao[i].used) {
            snprintf(err, errlen, "comedi rig: no channel for the %s output: give ao.%s=SUBDEV/CHAN/RANGE/AREF[/GAIN]",
                     out_keys[i], out_keys[i]);
            return -1;
        }
    return 0;
}

/* Sensor scaling: physical value of a board voltage. */
double tm_comedi_sensor_value(const tm_comedi_chan *c, double board_volts)
{
    return c->gain * board_volts + c->offset;
}

/* Board voltage for an actuator voltage, clamped to the output range [lo, hi]. */
double tm_comedi_board_volts(const tm_comedi_chan *c, double actuator_volts, double lo, double hi)
{
    double v = actuator_volts / c->gain;
    if (isnan(v))
        v = 0.0;
    if (v > hi)
        v = hi;
    if (v < lo)
        v = lo;
    return v;
}

/* Master angle from a counter reading (wrap-around safe for a 32-bit counter). */
double tm_comedi_encoder_angle(uint32_t counts, uint32_t counts0, double counts_per_rev)
{
    int32_t d = (int32_t)(counts - counts0);
    return 2.0 * TM_COMEDI_PI * (double)d / counts_per_rev;
}

#if TM_HAVE_COMEDI

/* raw <-> board volts of one channel: the calibration polynomial when there is one, else the
 * range table (comedi_to_phys / comedi_from_phys). */
typedef struct {
    int poly_ok;
    comedi_polynomial_t poly;
    comedi_range range;
    lsampl_t maxdata;
    const char *source; /* "softcal", "hardcal" or "range table" */
} tm_comedi_conv;

double tm_comedi_to_volts(const tm_comedi_conv *cv, lsampl_t raw)
{
    if (cv->poly_ok)
        return comedi_to_physical(raw, &cv->poly);
    comedi_range r = cv->range;
    return comedi_to_phys(raw, &r, cv->maxdata);
}

lsampl_t tm_comedi_from_volts(const tm_comedi_conv *cv, double volts)
{
    /* inside the board's nominal range first: neither conversion may see a value beyond it */
    double lo = cv->range.min < cv->range.max ? cv->range.min : cv->range.max;
    double hi = cv->range.min < cv->range.max ? cv->range.max : cv->range.min;
    if (isnan(volts))
        volts = 0.0;
    volts = volts < lo ? lo : volts > hi ? hi : volts;
    if (cv->poly_ok) { /* a COMEDI_FROM_PHYSICAL polynomial: volts -> code (clamped below at 0) */
        lsampl_t raw = comedi_from_physical(volts, &cv->poly);
        return raw > cv->maxdata ? cv->maxdata : raw;
    }
    comedi_range r = cv->range;
    return comedi_from_phys(volts, &r, cv->maxdata);
}

typedef struct {
    tm_comedi_map map;
    comedi_t *dev;
    comedi_calibration_t *calib;
    tm_comedi_conv ai_conv[TM_N_MEAS], ao_conv[TM_N_OUT];
    lsampl_t ai_raw[TM_N_MEAS], ao_raw[TM_N_OUT], ao_zero[TM_N_OUT];
    lsampl_t enc_raw;
    uint32_t enc0;
    comedi_insn rd[TM_N_MEAS + 1], wr[TM_N_OUT], zero[TM_N_OUT];
    comedi_insnlist rl, wl, zl;
    int map_ai[TM_N_MEAS + 1]; /* which measurement each read instruction fills (-1: encoder) */
    uint64_t seq;
} comedi_rig;

static comedi_rig *g_open_rig; /* for the atexit handler: outputs to 0 V on exit() */

static void comedi_zero_outputs(comedi_rig *c)
{
    if (c == NULL || c->dev == NULL)
        return;
    if (comedi_do_insnlist(c->dev, &c->zl) != (int)c->zl.n_insns)
        for (unsigned i = 0; i < c->zl.n_insns; i++) /* the batch failed: try each channel on its own */
            comedi_data_write(c->dev, c->map.ao[i].subdev, c->map.ao[i].chan, c->map.ao[i].range, c->map.ao[i].aref,
                              c->ao_zero[i]);
}

static void comedi_atexit(void)
{
    comedi_zero_outputs(g_open_rig);
}

static int conv_init(comedi_rig *c, const tm_comedi_chan *ch, int want_type, enum comedi_conversion_direction dir,
                     tm_comedi_conv *cv, const char *what, char *err, size_t errlen)
{
    int type = comedi_get_subdevice_type(c->dev, ch->subdev);
    if (type != want_type) {
        snprintf(err, errlen, "comedi rig: %s: subdevice %u of %s is not an analog %s subdevice (type %d)", what,
                 ch->subdev, c->map.device, want_type == COMEDI_SUBD_AI ? "input" : "output", type);
        return -1;
    }
    int nch = comedi_get_n_channels(c->dev, ch->subdev), nr = comedi_get_n_ranges(c->dev, ch->subdev, ch->chan);
    if ((int)ch->chan >= nch || (int)ch->range >= nr) {
        snprintf(err, errlen, "comedi rig: %s: channel %u / range %u do not exist on subdevice %u (%d channels, %d ranges)",
                 what, ch->chan, ch->range, ch->subdev, nch, nr);
        return -1;
    }
    comedi_range *r = comedi_get_range(c->dev, ch->subdev, ch->chan, ch->range);
    cv->maxdata = comedi_get_maxdata(c->dev, ch->subdev, ch->chan);
    if (r == NULL || cv->maxdata == 0) {
        snprintf(err, errlen, "comedi rig: %s: cannot read the range table: %s", what, comedi_strerror(comedi_errno()));
        return -1;
    }
    cv->range = *r;
    cv->poly_ok = 0;
    cv->source = "range table";
    int flags = comedi_get_subdevice_flags(c->dev, ch->subdev);
    if (flags >= 0 && (flags & SDF_SOFT_CALIBRATED)) {
        if (c->calib != NULL &&
            comedi_get_softcal_converter(ch->subdev, ch->chan, ch->range, dir, c->calib, &cv->poly) == 0) {
            cv->poly_ok = 1;
            cv->source = "softcal";
        }
    } else if (comedi_get_hardcal_converter(c->dev, ch->subdev, ch->chan, ch->range, dir, &cv->poly) == 0) {
        cv->poly_ok = 1;
        cv->source = "hardcal";
    }
    return 0;
}

static void insn(comedi_insn *in, unsigned op, const tm_comedi_chan *ch, lsampl_t *data)
{
    memset(in, 0, sizeof *in);
    in->insn = op;
    in->n = 1;
    in->data = data;
    in->subdev = ch->subdev;
    in->chanspec = CR_PACK(ch->chan, ch->range, ch->aref);
}

static int comedi_open_rig(tm_rig *rig, int n_opts, char *const *opts, char *err, size_t errlen)
{
    comedi_rig *c = calloc(1, sizeof *c);
    if (c == NULL) {
        snprintf(err, errlen, "comedi rig: out of memory");
        return -1;
    }
    rig->impl = c;
    tm_comedi_map_init(&c->map);
    for (int i = 0; i < n_opts; i++)
        if (tm_comedi_parse_option(&c->map, opts[i], err, errlen) != 0)
            return -1;
    if (tm_comedi_check_map(&c->map, err, errlen) != 0)
        return -1;
    comedi_loglevel(0);
    c->dev = comedi_open(c->map.device);
    if (c->dev == NULL) {
        snprintf(err, errlen, "comedi rig: cannot open %s: %s: is the board configured (comedi_config) and the device "
                 "readable by this user? set device=/dev/comediN to use another",
                 c->map.device, comedi_strerror(comedi_errno()));
        return -1;
    }
    char *cal_path = comedi_get_default_calibration_path(c->dev);
    if (cal_path != NULL) {
        c->calib = comedi_parse_calibration_file(cal_path); /* NULL: no softcal file yet (comedi_soft_calibrate) */
        free(cal_path);
    }
    /* outputs first: they are zeroed before anything else happens */
    for (int i = 0; i < TM_N_OUT; i++) {
        char what[16];
        snprintf(what, sizeof what, "ao.%s", out_keys[i]);
        if (conv_init(c, &c->map.ao[i], COMEDI_SUBD_AO, COMEDI_FROM_PHYSICAL, &c->ao_conv[i], what, err, errlen) != 0)
            return -1;
        c->ao_zero[i] = tm_comedi_from_volts(&c->ao_conv[i], 0.0);
        insn(&c->wr[i], INSN_WRITE, &c->map.ao[i], &c->ao_raw[i]);
        insn(&c->zero[i], INSN_WRITE, &c->map.ao[i], &c->ao_zero[i]);
        c->zl.n_insns = (unsigned)i + 1; /* a later failure still zeroes the outputs configured so far */
        c->zl.insns = c->zero;
        comedi_zero_outputs(c);
    }
    c->wl.n_insns = TM_N_OUT;
    c->wl.insns = c->wr;
    g_open_rig = c;
    static int atexit_registered;
    if (!atexit_registered)
        atexit_registered = atexit(comedi_atexit) == 0;
    unsigned n = 0;
    for (int i = 0; i < TM_N_MEAS; i++) {
        if (!c->map.ai[i].used)
            continue;
        char what[16];
        snprintf(what, sizeof what, "ai.%s", tm_meas_names[i]);
        if (conv_init(c, &c->map.ai[i], COMEDI_SUBD_AI, COMEDI_TO_PHYSICAL, &c->ai_conv[i], what, err, errlen) != 0)
            return -1;
        insn(&c->rd[n], INSN_READ, &c->map.ai[i], &c->ai_raw[i]);
        c->map_ai[n++] = i;
    }
    if (c->map.enc_used) {
        if (comedi_get_subdevice_type(c->dev, c->map.enc_subdev) != COMEDI_SUBD_COUNTER) {
            snprintf(err, errlen, "comedi rig: enc.theta: subdevice %u of %s is not a counter", c->map.enc_subdev,
                     c->map.device);
            return -1;
        }
        tm_comedi_chan ch = {1, c->map.enc_subdev, c->map.enc_chan, 0, 0, 1.0, 0.0};
        insn(&c->rd[n], INSN_READ, &ch, &c->enc_raw);
        c->map_ai[n++] = -1;
    }
    c->rl.n_insns = n;
    c->rl.insns = c->rd;
    if (comedi_do_insnlist(c->dev, &c->rl) != (int)n) {
        snprintf(err, errlen, "comedi rig: the first sensor read on %s failed: %s", c->map.device,
                 comedi_strerror(comedi_errno()));
        return -1;
    }
    c->enc0 = (uint32_t)c->enc_raw;
    return 0;
}

static int comedi_read_rig(tm_rig *rig, tm_sample *out, char *err, size_t errlen)
{
    comedi_rig *c = rig->impl;
    int got = comedi_do_insnlist(c->dev, &c->rl);
    if (got != (int)c->rl.n_insns) {
        snprintf(err, errlen, "comedi: sensor batch on %s: %d of %u instructions done: %s", c->map.device, got,
                 c->rl.n_insns, comedi_strerror(comedi_errno()));
        return -1;
    }
    for (unsigned k = 0; k < c->rl.n_insns; k++) {
        int i = c->map_ai[k];
        if (i < 0)
            out->meas[TM_THETA] = tm_comedi_encoder_angle((uint32_t)c->enc_raw, c->enc0, c->map.enc_counts_per_rev);
        else
            out->meas[i] = tm_comedi_sensor_value(&c->map.ai[i], tm_comedi_to_volts(&c->ai_conv[i], c->ai_raw[i]));
    }
    out->seq = ++c->seq;
    return 0;
}

static int comedi_write_rig(tm_rig *rig, const double volts[TM_N_OUT], char *err, size_t errlen)
{
    comedi_rig *c = rig->impl;
    for (int i = 0; i < TM_N_OUT; i++) {
        const comedi_range *r = &c->ao_conv[i].range;
        double lo = r->min < r->max ? r->min : r->max, hi = r->min < r->max ? r->max : r->min;
        c->ao_raw[i] = tm_comedi_from_volts(&c->ao_conv[i], tm_comedi_board_volts(&c->map.ao[i], volts[i], lo, hi));
    }
    int got = comedi_do_insnlist(c->dev, &c->wl);
    if (got != (int)c->wl.n_insns) {
        snprintf(err, errlen, "comedi: output batch on %s: %d of %u instructions done: %s", c->map.device, got,
                 c->wl.n_insns, comedi_strerror(comedi_errno()));
        return -1;
    }
    memcpy(rig->last_out, volts, sizeof(double) * TM_N_OUT);
    return 0;
}

static void comedi_safe_rig(tm_rig *rig)
{
    for (int i = 0; i < TM_N_OUT; i++)
        rig->last_out[i] = 0.0;
    comedi_zero_outputs(rig->impl);
}

static void comedi_close_rig(tm_rig *rig)
{
    comedi_rig *c = rig->impl;
    if (c != NULL) {
        comedi_zero_outputs(c);
        if (c->dev != NULL)
            comedi_close(c->dev);
        if (c->calib != NULL)
            comedi_cleanup_calibration(c->calib);
        if (g_open_rig == c)
            g_open_rig = NULL;
        free(c);
    }
    rig->impl = NULL;
}

#else /* no comedilib: the backend is listed, and says what is missing */

static int comedi_open_rig(tm_rig *rig, int n_opts, char *const *opts, char *err, size_t errlen)
{
    (void)n_opts;
    (void)opts;
    rig->impl = NULL;
    snprintf(err, errlen, "comedi rig: this program was built without comedilib: install it "
             "(Debian: apt-get install libcomedi-dev, or `make deps`) and rebuild (telemicro-runtime build DIR)");
    return -1;
}

static int comedi_read_rig(tm_rig *rig, tm_sample *out, char *err, size_t errlen)
{
    (void)rig;
    (void)out;
    snprintf(err, errlen, "comedi rig: not available (built without comedilib)");
    return -1;
}

static int comedi_write_rig(tm_rig *rig, const double volts[TM_N_OUT], char *err, size_t errlen)
{
    (void)rig;
    (void)volts;
    snprintf(err, errlen, "comedi rig: not available (built without comedilib)");
    return -1;
}

static void comedi_safe_rig(tm_rig *rig)
{
    for (int i = 0; i < TM_N_OUT; i++)
        rig->last_out[i] = 0.0;
}

static void comedi_close_rig(tm_rig *rig)
{
    rig->impl = NULL;
}

#endif

const tm_rig_ops tm_rig_comedi_ops = {
    "comedi",
#if TM_HAVE_COMEDI
    "Linux DAQ board through comedilib (channel map from the design's [runtime] section)",
#else
    "Linux DAQ board through comedilib (NOT AVAILABLE: built without libcomedi-dev)",
#endif
    comedi_open_rig,
    comedi_read_rig,
    comedi_write_rig,
    comedi_safe_rig,
    comedi_close_rig,
};
