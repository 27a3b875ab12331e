/* The start-up integrity check (tm_seal.h).  SHA-256 is OpenSSL's (libcrypto). */
#include <stdio.h>
#include <string.h>

#include <openssl/evp.h>

#include "tm_seal.h"

struct tm_seal {
    EVP_MD_CTX *md;
    int ok;
};

static void put(tm_seal *s, const void *p, size_t n)
{
    if (s->ok && EVP_DigestUpdate(s->md, p, n) != 1)
        s->ok = 0;
}

static void put_u64(tm_seal *s, uint64_t v)
{
    uint8_t b[8];
    for (int i = 0; i < 8; i++)
        b[i] = (uint8_t)(v >> (8 * i));
    put(s, b, 8);
}

static void put_text(tm_seal *s, const char *t)
{
    size_t n = strlen(t);
    put_u64(s, (uint64_t)n);
    put(s, t, n);
}

void tm_seal_f64(tm_seal *s, const char *tag, const double *v, size_t n)
{
    put_text(s, tag);
    put_u64(s, (uint64_t)n);
    for (size_t i = 0; i < n; i++) {
        uint64_t u;
        memcpy(&u, &v[i], sizeof u);
        put_u64(s, u);
    }
}

void tm_seal_i64(tm_seal *s, const char *tag, const long long *v, size_t n)
{
    put_text(s, tag);
    put_u64(s, (uint64_t)n);
    for (size_t i = 0; i < n; i++)
        put_u64(s, (uint64_t)v[i]);
}

void tm_seal_str(tm_seal *s, const char *tag, const char *const *v, size_t n)
{
    put_text(s, tag);
    put_u64(s, (uint64_t)n);
    for (size_t i = 0; i < n; i++)
        put_text(s, v[i]);
}

int tm_seal_tables(char hex[65])
{
    tm_seal s = {EVP_MD_CTX_new(), 1};
    unsigned char md[32];
    unsigned int len = 0;
    if (s.md == NULL || EVP_DigestInit_ex(s.md, EVP_sha256(), NULL) != 1)
        s.ok = 0;
    tm_design_seal(&s);
    if (s.ok && (EVP_DigestFinal_ex(s.md, md, &len) != 1 || len != 32))
        s.ok = 0;
    EVP_MD_CTX_free(s.md);
    if (!s.ok)
        return -1;
    for (int i = 0; i < 32; i++)
        snprintf(hex + 2 * i, 3, "%02x", md[i]);
    return 0;
}

int tm_seal_check(const char *expect_tables, char hex[65], char *err, size_t errlen)
{
    if (tm_seal_tables(hex) != 0) {
        snprintf(err, errlen, "cannot compute the tables' sha256 (libcrypto failed)");
        return -1;
    }
    if (strcmp(hex, tm_tables_sha256) != 0) {
        snprintf(err, errlen,
                 "tm_design.c was changed after generate: its constant tables hash to %.16s..., the gate sealed "
                 "%.16s...: regenerate with telemicro-runtime generate and build",
                 hex, tm_tables_sha256);
        return -1;
    }
    if (expect_tables != NULL && strcmp(hex, expect_tables) != 0) {
        snprintf(err, errlen,
                 "this binary's tables (%.16s...) are not the ones of manifest.json (tables_sha256 %.16s...): it was "
                 "built from another generation; rebuild with telemicro-runtime build",
                 hex, expect_tables);
        return -1;
    }
    return 0;
}
