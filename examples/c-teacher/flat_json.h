/*
 * A parser for the flat JSON objects moc hands a C plugin as its config, e.g.
 * {"bins":4,"explore":0.2}: numbers only, no nesting. Unknown keys are errors naming the valid
 * ones, so a typo in a manifest fails as it does for a built-in plugin.
 */
#ifndef FLAT_JSON_H
#define FLAT_JSON_H

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "moc_plugin.h"

/* One known key: the parsed value lands in *value (left unchanged when the key is absent). */
typedef struct FlatField {
    const char *key;
    double *value;
} FlatField;

/* A MocString holding a copy of `text` (malloc'd; freed by the plugin's free_string). */
static MocString flat_string(const char *text) {
    MocString s;
    size_t n = strlen(text);
    s.ptr = (uint8_t *)malloc(n ? n : 1);
    if (s.ptr) memcpy(s.ptr, text, n);
    s.len = s.ptr ? n : 0;
    s.cap = s.len;
    return s;
}

static void flat_error(MocString *err, const char *msg) {
    if (err) *err = flat_string(msg);
}

static const char *flat_skip(const char *p, const char *end) {
    while (p < end && (*p == ' ' || *p == '\n' || *p == '\t' || *p == '\r')) p++;
    return p;
}

/* Parses `{"key": number, ...}` of `len` bytes into `fields`; returns 0, or 1 with *err set. */
static int flat_parse(const uint8_t *config, size_t len, FlatField *fields, size_t n_fields,
                      MocString *err) {
    char msg[256];
    const char *p = (const char *)config, *end = p + len;
    p = flat_skip(p, end);
    if (p == end || *p != '{') {
        flat_error(err, "config: expected a JSON object");
        return 1;
    }
    p = flat_skip(p + 1, end);
    if (p < end && *p == '}') return 0;
    for (;;) {
        char key[64];
        size_t k = 0, i;
        FlatField *field = NULL;
        char number[64];
        char *stop;
        p = flat_skip(p, end);
        if (p == end || *p != '"') {
            flat_error(err, "config: expected a key");
            return 1;
        }
        p++;
        while (p < end && *p != '"' && k + 1 < sizeof key) key[k++] = *p++;
        key[k] = 0;
        if (p == end || *p != '"') {
            flat_error(err, "config: unterminated or too long key");
            return 1;
        }
        p = flat_skip(p + 1, end);
        if (p == end || *p != ':') {
            flat_error(err, "config: expected ':'");
            return 1;
        }
        p = flat_skip(p + 1, end);
        for (i = 0; i < n_fields; i++)
            if (strcmp(fields[i].key, key) == 0) field = &fields[i];
        if (!field) {
            size_t used = (size_t)snprintf(msg, sizeof msg, "unknown field `%s`, expected one of", key);
            for (i = 0; i < n_fields && used < sizeof msg; i++)
                used += (size_t)snprintf(msg + used, sizeof msg - used, "%s `%s`", i ? "," : "",
                                         fields[i].key);
            flat_error(err, msg);
            return 1;
        }
        k = 0;
        while (p < end && k + 1 < sizeof number && (strchr("+-.eE", *p) || (*p >= '0' && *p <= '9')))
            number[k++] = *p++;
        number[k] = 0;
        *field->value = strtod(number, &stop);
        if (k == 0 || *stop != 0) {
            snprintf(msg, sizeof msg, "field `%s`: expected a number", key);
            flat_error(err, msg);
            return 1;
        }
        p = flat_skip(p, end);
        if (p < end && *p == ',') {
            p++;
            continue;
        }
        if (p < end && *p == '}') return 0;
        flat_error(err, "config: expected ',' or '}'");
        return 1;
    }
}

/* splitmix64: the seed mixer and the RNG of the C examples (state = one uint64_t). */
static uint64_t flat_splitmix(uint64_t *state) {
    uint64_t z = (*state += 0x9E3779B97F4A7C15ull);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
    return z ^ (z >> 31);
}

/* A uniform float in [0, 1). */
static float flat_uniform(uint64_t *state) {
    return (float)(flat_splitmix(state) >> 40) * (1.0f / 16777216.0f);
}

#endif /* FLAT_JSON_H */
