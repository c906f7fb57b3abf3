/* homnet's default estimator for two photographs from C (hosted builds: the `aligner` feature):
 * the bundled models read from a homnet checkout, two 8-bit grey images of any size (binary
 * PGM files here), the homography from A to B and whether to trust it. One line per value, the
 * matrix as bit patterns; run.sh compares them with homnet-train's Aligner on the same files
 * (ffi/examples/align_reference.rs).
 *
 *   align_host HOME A.pgm B.pgm */
#define HOMNET_ALIGNER
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "homnet.h"

/* A binary PGM (P5, maxval 255, no comments) into a malloc'd buffer; NULL with a message when
 * the file is not one. */
static uint8_t *read_pgm(const char *path, size_t *width, size_t *height) {
    FILE *f = fopen(path, "rb");
    if (!f) { fprintf(stderr, "cannot open %s\n", path); return NULL; }
    unsigned w = 0, h = 0, maxval = 0;
    if (fscanf(f, "P5 %u %u %u", &w, &h, &maxval) != 3 || maxval != 255 || w == 0 || h == 0 || fgetc(f) == EOF) {
        fprintf(stderr, "%s is not an 8-bit binary PGM\n", path);
        fclose(f);
        return NULL;
    }
    size_t n = (size_t)w * h;
    uint8_t *px = malloc(n);
    if (!px || fread(px, 1, n, f) != n) { fprintf(stderr, "%s is cut short\n", path); fclose(f); free(px); return NULL; }
    fclose(f);
    *width = w;
    *height = h;
    return px;
}

static const char *route_name(enum homnet_route r) {
    switch (r) {
    case HOMNET_ROUTE_FEATURES: return "features";
    case HOMNET_ROUTE_FEATURES_REFINED: return "features+refine";
    case HOMNET_ROUTE_CASCADE: return "cascade";
    case HOMNET_ROUTE_CASCADE_REFINED: return "cascade+refine";
    }
    return "unknown";
}

int main(int argc, char **argv) {
    if (argc != 4) { fprintf(stderr, "usage: align_host HOME A.pgm B.pgm\n"); return 2; }
    char message[HOMNET_MESSAGE_BYTES];
    struct homnet_aligner *aligner = NULL;
    enum homnet_status s = homnet_aligner_new(argv[1], &aligner, message, sizeof message);
    if (s != HOMNET_STATUS_OK) { printf("homnet_aligner_new: %s: %s\n", homnet_status_name(s), message); return 1; }
    size_t wa, ha, wb, hb;
    uint8_t *a = read_pgm(argv[2], &wa, &ha), *b = read_pgm(argv[3], &wb, &hb);
    if (!a || !b) { free(a); free(b); homnet_aligner_free(aligner); return 1; }
    struct homnet_image ia = { a, wa, ha, wa }, ib = { b, wb, hb, wb };
    struct homnet_alignment out;
    s = homnet_align(aligner, &ia, &ib, &out);
    printf("status %s\n", homnet_status_name(s));
    if (s == HOMNET_STATUS_OK) {
        printf("route %s\ntrusted %d\nmatches %u\ninliers %u\n", route_name(out.route), out.trusted, out.matches, out.inliers);
        for (int k = 0; k < 9; k++) {
            uint64_t bits;
            memcpy(&bits, &out.a_to_b[k], sizeof bits);
            printf("h%d %016llx\n", k, (unsigned long long)bits);
        }
    }
    printf("reason %s\n", out.reason);
    free(a);
    free(b);
    homnet_aligner_free(aligner);
    return s == HOMNET_STATUS_OK ? 0 : 1;
}
