/*
 * c-lp-grid: a learning-progress teacher written in C, loaded by moc at run time.
 *
 * The task box is cut into bins^dim cells. Each cell keeps two exponential moving averages of
 * the competence (fractional success) of the episodes run on its tasks, a fast one and a slow
 * one; their gap |fast - slow| is the cell's learning progress (Oudeyer et al.'s absolute
 * learning progress, as in RIAC/ALP-GMM, on a fixed grid). A proposal picks a cell with
 * probability proportional to its progress (uniformly with probability `explore`, or while no
 * cell shows progress) and a uniform point inside it. The RNG and every average are saved.
 *
 * Build: cc -std=c99 -Wall -Wextra -Werror -O2 -shared -fPIC -o libc_teacher.so teacher.c line_env.c -lm
 * Use:   moc --plugin ./libc_teacher.so plugins
 */
#include <math.h>

#include "flat_json.h"

#define GRID_MAX_CELLS 4096
#define GRID_MAX_DIM 8
#define GRID_MAGIC 0x47434f4du /* "MOCG" */

typedef struct Grid {
    size_t dim, bins, cells;
    float low[GRID_MAX_DIM], high[GRID_MAX_DIM];
    double explore, fast_rate, slow_rate;
    uint64_t rng;
    float fast[GRID_MAX_CELLS], slow[GRID_MAX_CELLS];
    uint32_t seen[GRID_MAX_CELLS];
} Grid;

typedef struct GridConfig {
    double bins, explore, fast_rate, slow_rate;
} GridConfig;

static void free_string(MocString s) { free(s.ptr); }

static int read_config(const uint8_t *config, size_t len, GridConfig *c, MocString *err) {
    FlatField fields[] = {{"bins", &c->bins},
                          {"explore", &c->explore},
                          {"fast_rate", &c->fast_rate},
                          {"slow_rate", &c->slow_rate}};
    c->bins = 4;
    c->explore = 0.2;
    c->fast_rate = 0.3;
    c->slow_rate = 0.05;
    if (flat_parse(config, len, fields, 4, err)) return MOC_ERROR;
    if (c->bins < 1 || c->bins > 64 || c->bins != floor(c->bins)) {
        flat_error(err, "field `bins`: must be an integer in [1, 64]");
        return MOC_ERROR;
    }
    if (!(c->explore >= 0 && c->explore <= 1)) {
        flat_error(err, "field `explore`: must be in [0, 1]");
        return MOC_ERROR;
    }
    if (!(c->slow_rate > 0 && c->slow_rate < c->fast_rate && c->fast_rate <= 1)) {
        flat_error(err, "fields `slow_rate` < `fast_rate` must lie in (0, 1]");
        return MOC_ERROR;
    }
    return MOC_OK;
}

static int32_t default_config(MocString *out) {
    *out = flat_string("{\"bins\":4,\"explore\":0.2,\"fast_rate\":0.3,\"slow_rate\":0.05}");
    return MOC_OK;
}

static int32_t check_config(const uint8_t *config, size_t len, MocString *err) {
    GridConfig c;
    return read_config(config, len, &c, err);
}

static int32_t create(const uint8_t *config, size_t len, const MocTeacherInit *init,
                      void **handle, MocString *err) {
    GridConfig c;
    Grid *g;
    size_t d, cells = 1;
    if (read_config(config, len, &c, err)) return MOC_ERROR;
    if (init->dim == 0 || init->dim > GRID_MAX_DIM) {
        flat_error(err, "c-lp-grid: the task box needs 1 to 8 dimensions");
        return MOC_ERROR;
    }
    for (d = 0; d < init->dim; d++) {
        cells *= (size_t)c.bins;
        if (cells > GRID_MAX_CELLS) {
            flat_error(err, "c-lp-grid: bins^dim exceeds 4096 cells; lower `bins`");
            return MOC_ERROR;
        }
    }
    g = (Grid *)calloc(1, sizeof *g);
    if (!g) {
        flat_error(err, "c-lp-grid: out of memory");
        return MOC_ERROR;
    }
    g->dim = init->dim;
    g->bins = (size_t)c.bins;
    g->cells = cells;
    g->explore = c.explore;
    g->fast_rate = c.fast_rate;
    g->slow_rate = c.slow_rate;
    g->rng = init->seed;
    for (d = 0; d < init->dim; d++) {
        g->low[d] = init->low[d];
        g->high[d] = init->high[d];
    }
    *handle = g;
    return MOC_OK;
}

static size_t cell_of(const Grid *g, const float *x) {
    size_t d, cell = 0, stride = 1;
    for (d = 0; d < g->dim; d++) {
        float w = g->high[d] - g->low[d];
        long i = w > 0 ? (long)floorf((x[d] - g->low[d]) / w * (float)g->bins) : 0;
        if (i < 0) i = 0;
        if (i >= (long)g->bins) i = (long)g->bins - 1;
        cell += (size_t)i * stride;
        stride *= g->bins;
    }
    return cell;
}

static int32_t propose(void *handle, float *task, size_t dim, MocString *err) {
    Grid *g = (Grid *)handle;
    double total = 0, pick;
    size_t c, cell = 0, d;
    if (dim != g->dim) {
        flat_error(err, "c-lp-grid: propose asked for another dimension");
        return MOC_ERROR;
    }
    for (c = 0; c < g->cells; c++)
        if (g->seen[c]) total += fabsf(g->fast[c] - g->slow[c]);
    if (flat_uniform(&g->rng) < g->explore || total <= 0) {
        cell = (size_t)(flat_uniform(&g->rng) * (float)g->cells);
        if (cell >= g->cells) cell = g->cells - 1;
    } else {
        pick = flat_uniform(&g->rng) * total;
        for (c = 0; c < g->cells; c++) {
            if (!g->seen[c]) continue;
            cell = c;
            pick -= fabsf(g->fast[c] - g->slow[c]);
            if (pick < 0) break;
        }
    }
    for (d = 0; d < g->dim; d++) {
        size_t i = cell % g->bins;
        float u = ((float)i + flat_uniform(&g->rng)) / (float)g->bins;
        float x = g->low[d] + u * (g->high[d] - g->low[d]);
        task[d] = x > g->high[d] ? g->high[d] : x;
        cell /= g->bins;
    }
    return MOC_OK;
}

static int32_t observe(void *handle, const float *task, size_t dim, const MocOutcome *outcome,
                       MocString *err) {
    Grid *g = (Grid *)handle;
    size_t c;
    float competence = outcome->fractional_success;
    if (dim != g->dim) {
        flat_error(err, "c-lp-grid: observe got another dimension");
        return MOC_ERROR;
    }
    c = cell_of(g, task);
    if (g->seen[c] == 0) {
        g->fast[c] = g->slow[c] = competence;
    } else {
        g->fast[c] += (float)g->fast_rate * (competence - g->fast[c]);
        g->slow[c] += (float)g->slow_rate * (competence - g->slow[c]);
    }
    g->seen[c]++;
    return MOC_OK;
}

/* State: magic, dim, bins, rng, then fast/slow/seen of every cell. */
static size_t state_size(const Grid *g) {
    return 3 * sizeof(uint32_t) + sizeof(uint64_t) +
           g->cells * (2 * sizeof(float) + sizeof(uint32_t));
}

static int32_t save(void *handle, MocString *out, MocString *err) {
    Grid *g = (Grid *)handle;
    size_t n = state_size(g);
    uint32_t header[3];
    uint8_t *p = (uint8_t *)malloc(n);
    if (!p) {
        flat_error(err, "c-lp-grid: out of memory");
        return MOC_ERROR;
    }
    header[0] = GRID_MAGIC;
    header[1] = (uint32_t)g->dim;
    header[2] = (uint32_t)g->bins;
    out->ptr = p;
    out->len = out->cap = n;
    memcpy(p, header, sizeof header), p += sizeof header;
    memcpy(p, &g->rng, sizeof g->rng), p += sizeof g->rng;
    memcpy(p, g->fast, g->cells * sizeof(float)), p += g->cells * sizeof(float);
    memcpy(p, g->slow, g->cells * sizeof(float)), p += g->cells * sizeof(float);
    memcpy(p, g->seen, g->cells * sizeof(uint32_t));
    return MOC_OK;
}

static int32_t load(void *handle, const uint8_t *bytes, size_t len, MocString *err) {
    Grid *g = (Grid *)handle;
    uint32_t header[3];
    const uint8_t *p = bytes;
    if (len != state_size(g)) {
        flat_error(err, "c-lp-grid: the saved state has another size (other bins or box?)");
        return MOC_ERROR;
    }
    memcpy(header, p, sizeof header), p += sizeof header;
    if (header[0] != GRID_MAGIC || header[1] != g->dim || header[2] != g->bins) {
        flat_error(err, "c-lp-grid: the saved state is not of this grid");
        return MOC_ERROR;
    }
    memcpy(&g->rng, p, sizeof g->rng), p += sizeof g->rng;
    memcpy(g->fast, p, g->cells * sizeof(float)), p += g->cells * sizeof(float);
    memcpy(g->slow, p, g->cells * sizeof(float)), p += g->cells * sizeof(float);
    memcpy(g->seen, p, g->cells * sizeof(uint32_t));
    return MOC_OK;
}

static void destroy(void *handle) { free(handle); }

static const MocTeacherVTable GRID_TEACHER = {
    "c-lp-grid",
    "C example: learning progress over a grid of the task box",
    default_config,
    check_config,
    create,
    propose,
    observe,
    NULL, /* task_rejected: a rejected task teaches this teacher nothing */
    save,
    load,
    destroy,
    free_string,
};

/* The environment lives in line_env.c. */
const MocEnvVTable *c_line_env(void);

uint32_t moc_plugin_abi_version(void) { return MOC_ABI_VERSION; }

int32_t moc_plugin_entry(const MocHostApi *host) {
    if (host->register_teacher(host->context, &GRID_TEACHER) != 0) return 1;
    if (host->register_env(host->context, c_line_env()) != 0) return 1;
    return 0;
}
