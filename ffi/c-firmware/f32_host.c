/* homnet from C with the f32 engine: the bundled f32 stages (homnet train's weights files) on
 * the firmware test pairs, one network and the 2- and 3-stage cascades, through the C ABI.
 * Host only: the f32 compact model (5.7 MB) does not fit the Cortex-M7 profile's 2 MB of flash.
 * One line per estimate, every value as its bit pattern; run.sh compares them with homnet-core's
 * f32 engine (ffi/examples/f32_reference.rs).
 *
 *   f32_host STAGE1 STAGE2 STAGE3 PAIRS
 *
 * The files are read into memory here; on a board the weights file would sit in flash and the
 * storage be a static buffer. */
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "homnet.h"

static uint8_t *read_file(const char *path, size_t *len) {
    FILE *f = fopen(path, "rb");
    if (!f) { fprintf(stderr, "cannot open %s\n", path); return NULL; }
    fseek(f, 0, SEEK_END);
    long n = ftell(f);
    fseek(f, 0, SEEK_SET);
    uint8_t *buf = n > 0 ? malloc((size_t)n) : NULL;
    if (!buf || fread(buf, 1, (size_t)n, f) != (size_t)n) { fprintf(stderr, "cannot read %s\n", path); fclose(f); free(buf); return NULL; }
    fclose(f);
    *len = (size_t)n;
    return buf;
}

static int check(const char *what, enum homnet_status s) {
    if (s != HOMNET_STATUS_OK) { printf("%s: %s\n", what, homnet_status_name(s)); return 1; }
    return 0;
}

int main(int argc, char **argv) {
    if (argc != 5) { fprintf(stderr, "usage: f32_host STAGE1 STAGE2 STAGE3 PAIRS\n"); return 2; }
    static struct homnet_model stages[3];
    uint8_t *files[3], *storage[3];
    for (int k = 0; k < 3; k++) {
        size_t len = 0, need = 0;
        if (!(files[k] = read_file(argv[1 + k], &len))) return 1;
        if (check("storage bytes", homnet_f32_storage_bytes(files[k], len, &need))) return 1;
        if (!(storage[k] = malloc(need))) return 1;
        char why[160];
        enum homnet_status s = homnet_f32_model_load_detail(files[k], len, storage[k], need, why, sizeof why);
        if (s != HOMNET_STATUS_OK) { printf("load %s: %s: %s\n", argv[1 + k], homnet_status_name(s), why); return 1; }
        if (check("load", homnet_f32_model_load(files[k], len, storage[k], need, &stages[k]))) return 1;
    }
    size_t side = 0, need = 0, pairs_len = 0;
    if (check("input side", homnet_input_side(&stages[0], &side))) return 1;
    if (check("arena bytes", homnet_arena_bytes(&stages[0], &need))) return 1;
    uint8_t *arena = malloc(need), *p = read_file(argv[4], &pairs_len);
    if (!arena || !p) return 1;
    uint32_t count = (uint32_t)p[0] | (uint32_t)p[1] << 8 | (uint32_t)p[2] << 16 | (uint32_t)p[3] << 24;
    size_t per = side * side;
    if (pairs_len != 4 + (size_t)count * 2 * per) { printf("the pairs file does not hold whole pairs of this side\n"); return 1; }
    const struct homnet_model *list[3] = {&stages[0], &stages[1], &stages[2]};
    for (uint32_t i = 0; i < count; i++) {
        const uint8_t *a = p + 4 + (size_t)i * 2 * per, *b = a + per;
        for (size_t n = 1; n <= 3; n++) {
            struct homnet_estimate e;
            if (check("estimate", homnet_estimate(list, n, a, b, side, arena, need, &e))) return 1;
            printf("pair %u stages %zu offsets", i, n);
            for (int k = 0; k < 8; k++) { uint32_t w; memcpy(&w, &e.offsets[k], 4); printf(" %08x", w); }
            printf(" h");
            for (int k = 0; k < 9; k++) { uint64_t w; memcpy(&w, &e.a_to_b[k], 8); printf(" %016llx", (unsigned long long)w); }
            printf("\n");
        }
    }
    return 0;
}
