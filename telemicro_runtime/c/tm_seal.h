/* The binary bound to its gate (telemicro_runtime/seal.py, docs/runtime.md "Integrity").
 *
 * At start-up the loop recomputes the SHA-256 of the constant tables compiled in from
 * tm_design.c (tm_design_seal() lists them, in the order of seal.py) and compares it with
 * tm_tables_sha256, the value sealed at generation (and with --expect-tables, the manifest's,
 * when the launcher passes it).  The generated Makefile also compiles in the names of the
 * generated files whose sha256 differs from SHA256SUMS (tm_sources_modified).  Any mismatch
 * refuses to run.
 *
 * Serialisation (seal.tables_digest): per table its tag, the number of values (u64 LE), the
 * values: f64 as IEEE-754 LE, i64 LE, strings as u64 LE length + bytes.
 */
#ifndef TM_SEAL_H
#define TM_SEAL_H

#include <stddef.h>
#include <stdint.h>

typedef struct tm_seal tm_seal;

void tm_seal_f64(tm_seal *s, const char *tag, const double *v, size_t n);
void tm_seal_i64(tm_seal *s, const char *tag, const long long *v, size_t n);
void tm_seal_str(tm_seal *s, const char *tag, const char *const *v, size_t n);

/* Generated into tm_design.c: feeds every constant table to the seal. */
void tm_design_seal(tm_seal *s);
extern const char tm_tables_sha256[];  /* sealed at generation (tm_design.c) */
/* Written by make into build/tm_sources.c (telemicro_rt only): the generated files whose sha256
 * differs from SHA256SUMS, "" when none. */
extern const char tm_sources_modified[];

/* The tables' SHA-256 as 64 hex digits + NUL; 0, or -1 when libcrypto fails. */
int tm_seal_tables(char hex[65]);
/* The start-up check of the tables (against tm_tables_sha256 and, when not NULL, the
 * manifest's expect_tables): 0, or -1 with the file and the fix in err. */
int tm_seal_check(const char *expect_tables, char hex[65], char *err, size_t errlen);

#endif
