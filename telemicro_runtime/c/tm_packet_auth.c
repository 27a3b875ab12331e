/* The authenticated rig link (version 2 of the packet, tm_packet.h) and key files.
 * HMAC-SHA256 through OpenSSL's EVP_MAC: each key's context is created once, at open, and
 * re-initialised per packet with the key it holds. */
#include <errno.h>
#include <stdio.h>
#include <string.h>
#include <sys/stat.h>

#include <openssl/core_names.h>
#include <openssl/crypto.h>
#include <openssl/evp.h>
#include <openssl/rand.h>

#include "tm_packet.h"

struct tm_pkt_auth {
    EVP_MAC *mac;
    EVP_MAC_CTX *ctx[2]; /* TM_PKT_KEY_SHARED, TM_PKT_KEY_SESSION */
    int have_session;
};

static const char session_label[] = "TMRP session";

void tm_pkt_auth_free(tm_pkt_auth *a)
{
    if (a == NULL)
        return;
    EVP_MAC_CTX_free(a->ctx[0]);
    EVP_MAC_CTX_free(a->ctx[1]);
    EVP_MAC_free(a->mac);
    OPENSSL_free(a);
}

static EVP_MAC_CTX *keyed(EVP_MAC *mac, const uint8_t *key, size_t keylen)
{
    OSSL_PARAM params[] = {OSSL_PARAM_construct_utf8_string(OSSL_MAC_PARAM_DIGEST, (char *)"SHA256", 0),
                           OSSL_PARAM_construct_end()};
    EVP_MAC_CTX *c = EVP_MAC_CTX_new(mac);
    if (c != NULL && EVP_MAC_init(c, key, keylen, params) != 1) {
        EVP_MAC_CTX_free(c);
        c = NULL;
    }
    return c;
}

tm_pkt_auth *tm_pkt_auth_new(const uint8_t *key, size_t keylen, char *err, size_t errlen)
{
    tm_pkt_auth *a = OPENSSL_zalloc(sizeof *a);
    if (a == NULL || (a->mac = EVP_MAC_fetch(NULL, "HMAC", NULL)) == NULL ||
        (a->ctx[TM_PKT_KEY_SHARED] = keyed(a->mac, key, keylen)) == NULL) {
        snprintf(err, errlen, "link: cannot set up HMAC-SHA256 (libcrypto)");
        tm_pkt_auth_free(a);
        return NULL;
    }
    return a;
}

uint64_t tm_pkt_auth_nonce(void)
{
    uint64_t n = 0;
    if (RAND_bytes((unsigned char *)&n, sizeof n) != 1)
        return 0;
    return n;
}

static int tag(EVP_MAC_CTX *c, const uint8_t *buf, size_t n, uint8_t out[32])
{
    size_t len = 0;
    return c != NULL && EVP_MAC_init(c, NULL, 0, NULL) == 1 && EVP_MAC_update(c, buf, n) == 1 &&
                   EVP_MAC_final(c, out, &len, 32) == 1 && len == 32
               ? 0
               : -1;
}

int tm_pkt_auth_session(tm_pkt_auth *a, uint64_t nonce_loop, uint64_t nonce_rig)
{
    uint8_t msg[sizeof session_label - 1 + 16], ks[32];
    memcpy(msg, session_label, sizeof session_label - 1);
    tm_put_u64(msg + sizeof session_label - 1, nonce_loop);
    tm_put_u64(msg + sizeof session_label - 1 + 8, nonce_rig);
    if (tag(a->ctx[TM_PKT_KEY_SHARED], msg, sizeof msg, ks) != 0)
        return -1;
    EVP_MAC_CTX_free(a->ctx[TM_PKT_KEY_SESSION]);
    a->ctx[TM_PKT_KEY_SESSION] = keyed(a->mac, ks, sizeof ks);
    OPENSSL_cleanse(ks, sizeof ks);
    a->have_session = a->ctx[TM_PKT_KEY_SESSION] != NULL;
    return a->have_session ? 0 : -1;
}

void tm_pkt_encode_auth(tm_pkt_auth *a, int which, const tm_pkt *p, uint64_t nonce, uint8_t *buf)
{
    tm_pkt_encode_version(p, TM_PKT_AUTH_VERSION, buf);
    tm_put_u64(buf + TM_PKT_NONCE_OFF, nonce);
    if (tag(a->ctx[which], buf, TM_PKT_TAG_OFF, buf + TM_PKT_TAG_OFF) != 0)
        memset(buf + TM_PKT_TAG_OFF, 0, 32); /* no key (yet): a tag that never verifies */
}

uint64_t tm_pkt_peek_nonce(const uint8_t *buf, size_t len)
{
    if (buf == NULL || tm_pkt_check(buf, len, 0, TM_PKT_AUTH_VERSION, TM_PKT_AUTH_SIZE) != TM_PKT_OK)
        return 0;
    return tm_get_u64(buf + TM_PKT_NONCE_OFF);
}

tm_pkt_reason tm_pkt_decode_auth(tm_pkt_auth *a, int which, const uint8_t *buf, size_t len, int expect_type,
                                 tm_pkt *p, uint64_t *nonce, tm_pkt_stats *stats)
{
    tm_pkt_reason r;
    if (buf == NULL)
        r = TM_PKT_SHORT;
    else if (len == TM_PKT_SIZE && tm_pkt_check(buf, len, expect_type, TM_PKT_VERSION, TM_PKT_SIZE) == TM_PKT_OK)
        r = TM_PKT_UNAUTH; /* well formed, but plain: anyone on the network can send that */
    else
        r = tm_pkt_check(buf, len, expect_type, TM_PKT_AUTH_VERSION, TM_PKT_AUTH_SIZE);
    if (r == TM_PKT_OK) {
        uint8_t want[32];
        if (tag(a->ctx[which], buf, TM_PKT_TAG_OFF, want) != 0 || CRYPTO_memcmp(want, buf + TM_PKT_TAG_OFF, 32) != 0)
            r = TM_PKT_BAD_TAG;
    }
    if (stats != NULL)
        stats->count[r]++;
    if (r == TM_PKT_OK) {
        tm_pkt_fields(buf, p);
        *nonce = tm_get_u64(buf + TM_PKT_NONCE_OFF);
    }
    return r;
}

int tm_key_read(const char *path, uint8_t *key, size_t cap, char *err, size_t errlen)
{
    struct stat st;
    FILE *f = fopen(path, "r");
    if (f == NULL) {
        snprintf(err, errlen, "cannot read the key file %s: %s", path, strerror(errno));
        return -1;
    }
    if (fstat(fileno(f), &st) != 0 || (st.st_mode & 077) != 0) {
        fclose(f);
        snprintf(err, errlen, "the key file %s is readable or writable by others (mode %04o): anyone who can read it "
                 "can sign commands; chmod 600 %s", path, (unsigned)(st.st_mode & 07777), path);
        return -1;
    }
    char hex[2 * TM_KEY_MAX + 2];
    size_t n = 0;
    int c, bad = 0;
    while ((c = fgetc(f)) != EOF) {
        if (c == ' ' || c == '\n' || c == '\r' || c == '\t')
            continue;
        if (n + 1 >= sizeof hex) {
            bad = 1;
            break;
        }
        hex[n++] = (char)c;
    }
    hex[n] = 0;
    fclose(f);
    size_t len = 0;
    if (bad || n == 0 || OPENSSL_hexstr2buf_ex(key, cap, &len, hex, '\0') != 1 || len < TM_KEY_MIN) {
        OPENSSL_cleanse(hex, sizeof hex);
        snprintf(err, errlen, "%s must hold %d to %zu bytes as hex digits (e.g. `openssl rand -hex 32 > %s; chmod 600 %s`)",
                 path, TM_KEY_MIN, cap, path, path);
        return -1;
    }
    OPENSSL_cleanse(hex, sizeof hex);
    return (int)len;
}
