/* Peer-benchmark driver for VolPack (Lacroute's shear-warp; Debian libvolpack1).
 *
 * Built by bench/peers/volpack_peer.py into a temporary directory (never committed):
 *     cc -O2 volpack_driver.c -lvolpack -lm
 * Usage: volpack_driver VOLUME.raw NX NY NZ MODE SIZE ERT TF.f32 R00 R01 R02 R10 R11 R12 R20 R21 R22
 *   VOLUME.raw  uint8, x fastest; MODE unshaded | shaded; SIZE square image side (pixels);
 *   TF.f32      the transfer function at v = 0..255: 256 float32 opacities, then 256 x 3 float32
 *               colours in [0, 1] (unshaded: looked up per voxel; shaded: a white Phong material
 *               weighted by the colour's mean, a black one by the rest);
 *   R           PermWeb's rotation matrix (row-major), used as VolPack's model matrix.
 * Start-up prints "octree_ms T" and "classify_ms T"; then one command per stdin line:
 *   raw        render the raw volume with its min-max octree  -> "ms T"
 *   cls        render the preclassified run-length volume     -> "ms T"
 *   img PATH   write the last image (SIZE*SIZE*3 bytes RGB, rows top-down) to PATH
 *   quit
 * A frame's time includes vpShadeTable (the shading table follows the view) and the render.
 * Everything VolPack computes (normals, classification, octree, compositing, warp) is
 * VolPack's own code; this file only sets it up with the benchmark's TF and view.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <volpack.h>

typedef struct { unsigned short normal; unsigned char density; unsigned char gradient; } ShadedVoxel;

static double now_ms(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return t.tv_sec * 1e3 + t.tv_nsec / 1e6;
}

static void check(vpContext *vpc, vpResult r, const char *what) {
    if (r != VP_OK) {
        fprintf(stderr, "VolPack error in %s: %s\n", what, vpGetErrorString(vpGetError(vpc)));
        exit(2);
    }
}

int main(int argc, char **argv) {
    if (argc != 18) {
        fprintf(stderr, "usage: %s VOLUME.raw NX NY NZ unshaded|shaded SIZE ERT TF.f32 R00..R22\n", argv[0]);
        return 1;
    }
    const char *path = argv[1];
    int nx = atoi(argv[2]), ny = atoi(argv[3]), nz = atoi(argv[4]);
    int shaded = strcmp(argv[5], "shaded") == 0;
    int size = atoi(argv[6]);
    double ert = atof(argv[7]);
    vpMatrix4 m;
    memset(m, 0, sizeof m);
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) m[i][j] = atof(argv[9 + 3 * i + j]);
    m[3][3] = 1.0;

    size_t n = (size_t)nx * ny * nz;
    unsigned char *density = malloc(n);
    FILE *f = fopen(path, "rb");
    if (!f || fread(density, 1, n, f) != n) { fprintf(stderr, "cannot read %s\n", path); return 2; }
    fclose(f);

    vpContext *vpc = vpCreateContext();
    check(vpc, vpSetVolumeSize(vpc, nx, ny, nz), "vpSetVolumeSize");
    /* voxel: a 2-byte shade index (VolPack's lookup shader needs a 2-byte colour field),
       the scalar, a gradient-magnitude byte.  Shaded: the index is VolPack's encoded normal
       (vpVolumeNormals).  Unshaded: the index is the scalar itself, looked up in a grey table. */
    ShadedVoxel *dummy = NULL;
    ShadedVoxel *voxels = malloc(n * sizeof(ShadedVoxel));
    int density_field = 1;
    check(vpc, vpSetVoxelSize(vpc, sizeof(ShadedVoxel), 3, 2, 1), "vpSetVoxelSize");
    check(vpc, vpSetVoxelField(vpc, 0, sizeof(short), vpFieldOffset(dummy, normal), shaded ? VP_NORM_MAX : 255),
          "shade index field");
    check(vpc, vpSetVoxelField(vpc, 1, 1, vpFieldOffset(dummy, density), 255), "density field");
    check(vpc, vpSetVoxelField(vpc, 2, 1, vpFieldOffset(dummy, gradient), VP_GRAD_MAX), "gradient field");
    check(vpc, vpSetRawVoxels(vpc, voxels, (int)(n * sizeof(ShadedVoxel)), sizeof(ShadedVoxel),
                              nx * sizeof(ShadedVoxel), nx * ny * sizeof(ShadedVoxel)), "vpSetRawVoxels");
    if (shaded) {
        check(vpc, vpVolumeNormals(vpc, density, (int)n, 1, 2, 0), "vpVolumeNormals");
    } else {
        for (size_t i = 0; i < n; i++) {
            voxels[i].normal = density[i];
            voxels[i].density = density[i];
            voxels[i].gradient = 0;
        }
    }

    /* classification and colour: the benchmark's TF, tabulated at v = 0..255 */
    static float opacity[256], rgb[256 * 3];
    FILE *tf = fopen(argv[8], "rb");
    if (!tf || fread(opacity, sizeof(float), 256, tf) != 256 || fread(rgb, sizeof(float), 768, tf) != 768) {
        fprintf(stderr, "cannot read the TF table %s\n", argv[8]);
        return 2;
    }
    fclose(tf);
    check(vpc, vpSetClassifierTable(vpc, 0, density_field, opacity, sizeof opacity), "classifier");
    check(vpc, vpSetd(vpc, VP_MIN_VOXEL_OPACITY, 1.0 / 255.0), "min voxel opacity");
    check(vpc, vpSetd(vpc, VP_MAX_RAY_OPACITY, ert), "max ray opacity");

    /* colour (unshaded: the TF's colour looked up by the scalar; shaded: two materials, white
       Phong ka .3 kd .6 ks .3 n 20 weighted by the colour's mean, black weighted by the rest) */
    static float grey[256 * 3];
    static float shade_table[(VP_NORM_MAX + 1) * 2 * 3];
    static float weights[256 * 2];
    if (shaded) {
        for (int v = 0; v < 256; v++) {
            float g = (rgb[3 * v] + rgb[3 * v + 1] + rgb[3 * v + 2]) / 3.0f;
            weights[2 * v] = g;
            weights[2 * v + 1] = 1.0f - g;
        }
        check(vpc, vpSetLookupShader(vpc, 3, 2, 0, shade_table, sizeof shade_table, 1, weights, sizeof weights),
              "vpSetLookupShader");
        check(vpc, vpSetMaterial(vpc, VP_MATERIAL0, VP_AMBIENT, VP_BOTH_SIDES, 0.3, 0.3, 0.3), "material");
        check(vpc, vpSetMaterial(vpc, VP_MATERIAL0, VP_DIFFUSE, VP_BOTH_SIDES, 0.6, 0.6, 0.6), "material");
        check(vpc, vpSetMaterial(vpc, VP_MATERIAL0, VP_SPECULAR, VP_BOTH_SIDES, 0.3, 0.3, 0.3), "material");
        check(vpc, vpSetMaterial(vpc, VP_MATERIAL0, VP_SHINYNESS, VP_BOTH_SIDES, 20.0, 0.0, 0.0), "material");
        check(vpc, vpSetMaterial(vpc, VP_MATERIAL1, VP_AMBIENT, VP_BOTH_SIDES, 0.0, 0.0, 0.0), "material");
        check(vpc, vpSetMaterial(vpc, VP_MATERIAL1, VP_DIFFUSE, VP_BOTH_SIDES, 0.0, 0.0, 0.0), "material");
        check(vpc, vpSetMaterial(vpc, VP_MATERIAL1, VP_SPECULAR, VP_BOTH_SIDES, 0.0, 0.0, 0.0), "material");
        check(vpc, vpSetMaterial(vpc, VP_MATERIAL1, VP_SHINYNESS, VP_BOTH_SIDES, 1.0, 0.0, 0.0), "material");
        check(vpc, vpSetLight(vpc, VP_LIGHT0, VP_DIRECTION, 0.0, 0.0, 1.0), "light");  /* headlight */
        check(vpc, vpSetLight(vpc, VP_LIGHT0, VP_COLOR, 1.0, 1.0, 1.0), "light");
        check(vpc, vpEnable(vpc, VP_LIGHT0, 1), "light");
    } else {
        for (int c = 0; c < 768; c++) grey[c] = 255.0f * rgb[c];  /* VolPack colours are 0..255 */
        check(vpc, vpSetLookupShader(vpc, 3, 1, 0, grey, sizeof grey, 0, NULL, 0), "vpSetLookupShader");
    }

    double t = now_ms();
    check(vpc, vpMinMaxOctreeThreshold(vpc, 0, 4), "octree threshold");
    check(vpc, vpCreateMinMaxOctree(vpc, 0, 4), "vpCreateMinMaxOctree");
    printf("octree_ms %.3f\n", now_ms() - t);
    t = now_ms();
    check(vpc, vpClassifyVolume(vpc), "vpClassifyVolume");
    printf("classify_ms %.3f\n", now_ms() - t);
    fflush(stdout);

    /* view: the volume (longest side = 1 object unit) at one pixel per voxel in a SIZE^2 image */
    int nmax = nx > ny ? (nx > nz ? nx : nz) : (ny > nz ? ny : nz);
    double half = 0.5 * size / nmax;
    check(vpc, vpCurrentMatrix(vpc, VP_MODEL), "matrix");
    check(vpc, vpSetMatrix(vpc, m), "matrix");
    check(vpc, vpCurrentMatrix(vpc, VP_PROJECT), "matrix");
    check(vpc, vpIdentityMatrix(vpc), "matrix");
    check(vpc, vpWindow(vpc, VP_PARALLEL, -half, half, -half, half, -half, half), "vpWindow");
    check(vpc, vpCurrentMatrix(vpc, VP_MODEL), "matrix");
    unsigned char *image = calloc((size_t)size * size * 3, 1);
    check(vpc, vpSetImage(vpc, image, size, size, size * 3, VP_RGB), "vpSetImage");

    char line[4096];
    while (fgets(line, sizeof line, stdin)) {
        if (strncmp(line, "raw", 3) == 0 || strncmp(line, "cls", 3) == 0) {
            t = now_ms();
            if (shaded) check(vpc, vpShadeTable(vpc), "vpShadeTable");
            if (line[0] == 'r') check(vpc, vpRenderRawVolume(vpc), "vpRenderRawVolume");
            else check(vpc, vpRenderClassifiedVolume(vpc), "vpRenderClassifiedVolume");
            printf("ms %.3f\n", now_ms() - t);
        } else if (strncmp(line, "img ", 4) == 0) {
            line[strcspn(line, "\n")] = 0;
            FILE *o = fopen(line + 4, "wb");
            if (!o || fwrite(image, 1, (size_t)size * size * 3, o) != (size_t)size * size * 3) printf("error\n");
            else printf("ok\n");
            if (o) fclose(o);
        } else if (strncmp(line, "quit", 4) == 0) {
            break;
        } else {
            printf("error unknown command\n");
        }
        fflush(stdout);
    }
    vpDestroyContext(vpc);
    return 0;
}
