/* Minimal JSON output helpers for the summary and the log's sidecar. */
#ifndef TM_JSON_H
#define TM_JSON_H

#include <stdio.h>

void tm_json_str(FILE *f, const char *s);
/* A number, or null when it is not finite (JSON has no NaN). */
void tm_json_num(FILE *f, double v);

#endif
