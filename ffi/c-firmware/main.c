/* homnet from C: the bundled int8 HomographyNet on the firmware test pairs, through the C ABI
 * (ffi/include/homnet.h): one network, or a cascade of up to three stage files (the board's
 * mobile stages), each pair estimated by every prefix of the cascade. The same file runs on the
 * host and on a Cortex-M7 under QEMU; each
 * prints one line per estimate with every value as its bit pattern, so the two outputs can be
 * compared bit for bit (run.sh does). All memory is static: the model stays where the linker
 * put it (flash on the board), the handles and the arena are arrays below; nothing is
 * allocated. */
#include <stddef.h>
#include <stdint.h>


#include "homnet.h"

/* Provided by the platform file (board_m7.c or host.c). */
void put_line(const char *line);

/* The model, the later stages (empty when not given) and the pairs, embedded by assets.S. */
extern const uint8_t homnet_model_file[], homnet_model_file_end[];
extern const uint8_t homnet_model2_file[], homnet_model2_file_end[];
extern const uint8_t homnet_model3_file[], homnet_model3_file_end[];
extern const uint8_t homnet_pairs_file[], homnet_pairs_file_end[];

#define ARENA_CAPACITY (520u * 1024u)
static uint8_t arena[ARENA_CAPACITY];
static struct homnet_model handles[3];

/* A line under construction. */
static char line[512];
static size_t used;

static void put(const char *s) {
    while (*s && used + 1 < sizeof line) line[used++] = *s++;
    line[used] = 0;
}
static void put_hex(uint64_t v, int digits) {
    char d[17];
    for (int i = digits - 1; i >= 0; i--, v >>= 4) d[i] = "0123456789abcdef"[v & 15];
    d[digits] = 0;
    put(d);
}
static void put_uint(size_t v) {
    char d[24];
    int n = 0;
    do { d[n++] = (char)('0' + v % 10); v /= 10; } while (v);
    char r[24];
    for (int i = 0; i < n; i++) r[i] = d[n - 1 - i];
    r[n] = 0;
    put(r);
}
static void flush(void) { put_line(line); used = 0; line[0] = 0; }

static int check(const char *what, enum homnet_status s) {
    if (s != HOMNET_STATUS_OK) {
        put(what); put(": "); put(homnet_status_name(s)); flush();
        return 1;
    }
    return 0;
}

int homnet_example_main(void) {
    const uint8_t *files[3] = {homnet_model_file, homnet_model2_file, homnet_model3_file};
    const uint8_t *ends[3] = {homnet_model_file_end, homnet_model2_file_end, homnet_model3_file_end};
    size_t count_files = 1;
    while (count_files < 3 && ends[count_files] != files[count_files]) count_files++;
    for (size_t k = 0; k < count_files; k++) {
        if (check("load", homnet_model_load(files[k], (size_t)(ends[k] - files[k]), &handles[k]))) return 1;
    }
    /* One file: the same file as a second handle, a two-stage "cascade" of stage 1 run twice,
     * exercises the cascade path (warp, residual, composition) within the board's 2 MB of flash. */
    size_t stages = count_files;
    if (count_files == 1) {
        if (check("load again", homnet_model_load(files[0], (size_t)(ends[0] - files[0]), &handles[1]))) return 1;
        stages = 2;
    }
    size_t model_len = (size_t)(ends[0] - files[0]);
    size_t side = 0, need = 0;
    if (check("input side", homnet_input_side(&handles[0], &side))) return 1;
    if (check("arena bytes", homnet_arena_bytes(&handles[0], &need))) return 1;
    put("model bytes "); put_uint(model_len); put(", stage files "); put_uint(count_files);
    put(", input side "); put_uint(side); put(", arena bytes "); put_uint(need); flush();
    if (need > ARENA_CAPACITY) { put("the static arena is too small"); flush(); return 1; }

    const uint8_t *p = homnet_pairs_file;
    uint32_t count = (uint32_t)p[0] | (uint32_t)p[1] << 8 | (uint32_t)p[2] << 16 | (uint32_t)p[3] << 24;
    size_t per = side * side;
    if ((size_t)(homnet_pairs_file_end - homnet_pairs_file) != 4 + (size_t)count * 2 * per) {
        put("the pairs file does not hold whole pairs of this side"); flush();
        return 1;
    }
    const struct homnet_model *list[3] = {&handles[0], &handles[1], &handles[2]};
    const struct homnet_model *const *one = list;
    for (uint32_t i = 0; i < count; i++) {
        const uint8_t *a = p + 4 + (size_t)i * 2 * per, *b = a + per;
        for (size_t n = 1; n <= stages; n++) {
            struct homnet_estimate e;
            enum homnet_status s = homnet_estimate(list, n, a, b, side, arena, need, &e);
            if (check("estimate", s)) return 1;
            put("pair "); put_uint(i); put(" stages "); put_uint(n); put(" offsets");
            for (int k = 0; k < 8; k++) { uint32_t w; __builtin_memcpy(&w, &e.offsets[k], 4); put(" "); put_hex(w, 8); }
            put(" h");
            for (int k = 0; k < 9; k++) { uint64_t w; __builtin_memcpy(&w, &e.a_to_b[k], 8); put(" "); put_hex(w, 16); }
            flush();
        }
    }
    /* Errors are statuses: a stride below the side, an arena one byte short, an empty handle. */
    struct homnet_estimate e;
    struct homnet_model empty;
    __builtin_memset(&empty, 0, sizeof empty);
    const struct homnet_model *none[1] = {&empty};
    const uint8_t *a = p + 4;
    put("stride too small: ");
    put(homnet_status_name(homnet_estimate(one, 1, a, a + per, side - 1, arena, need, &e))); flush();
    put("arena one byte short: ");
    put(homnet_status_name(homnet_estimate(one, 1, a, a + per, side, arena, need - 1, &e))); flush();
    put("unfilled handle: ");
    put(homnet_status_name(homnet_estimate(none, 1, a, a + per, side, arena, need, &e))); flush();
    put("truncated model: ");
    put(homnet_status_name(homnet_model_load(files[0], 1000, &empty))); flush();
    put("done"); flush();
    return 0;
}
