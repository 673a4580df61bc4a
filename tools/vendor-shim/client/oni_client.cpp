/*
 * The vendor tests' OpenNI2 client (C++ only because OpenNI2's C API headers are C++): opens the
 * first device through OpenNI2 (so through PrimeSense's libPS1080.so), prints what the driver
 * reports about it, streams depth and writes every frame to a file for the Rust test to compare
 * with the simulator and the project's driver.
 *
 *   oni_client WIDTH HEIGHT FPS FRAMES OUT.bin
 *
 * stdout: one "key=value" line per fact (device list, firmware version, serial, intrinsics),
 * then "frames=N". OUT.bin: per frame a 24-byte little-endian header
 * {u32 width, u32 height, u64 timestamp_us, i32 frame_index, u32 data_bytes} and the
 * DEPTH_1_MM pixels (u16, row-major).
 *
 * Exit codes: 0 ok, 2 usage, 3 no device, 4 a call failed (its name and OpenNI's extended error
 * are printed on stderr).
 */
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include <OniCAPI.h>
#include <PS1080.h>

static int fail(const char *what, OniStatus rc)
{
    fprintf(stderr, "%s failed (%d): %s\n", what, (int)rc, oniGetExtendedError());
    return 4;
}

/* PS1080 integer stream properties are unsigned 64-bit, real ones double. */
static void print_u64(OniStreamHandle s, const char *key, int id)
{
    uint64_t v = 0;
    int size = sizeof(v);
    if (oniStreamGetProperty(s, id, &v, &size) == ONI_STATUS_OK)
        printf("%s=%llu\n", key, (unsigned long long)v);
    else
        printf("%s=unavailable\n", key);
}

static void print_double(OniStreamHandle s, const char *key, int id)
{
    double v = 0;
    int size = sizeof(v);
    if (oniStreamGetProperty(s, id, &v, &size) == ONI_STATUS_OK)
        printf("%s=%.9g\n", key, v);
    else
        printf("%s=unavailable\n", key);
}

static void print_float(OniStreamHandle s, const char *key, int id)
{
    float v = 0;
    int size = sizeof(v);
    if (oniStreamGetProperty(s, id, &v, &size) == ONI_STATUS_OK)
        printf("%s=%.9g\n", key, v);
    else
        printf("%s=unavailable\n", key);
}

int main(int argc, char **argv)
{
    if (argc != 6) {
        fprintf(stderr, "usage: %s WIDTH HEIGHT FPS FRAMES OUT.bin\n", argv[0]);
        return 2;
    }
    int width = atoi(argv[1]), height = atoi(argv[2]), fps = atoi(argv[3]);
    int frames = atoi(argv[4]);
    FILE *out = fopen(argv[5], "wb");
    if (!out) {
        perror(argv[5]);
        return 2;
    }
    setvbuf(stdout, NULL, _IOLBF, 0);

    OniStatus rc = oniInitialize(ONI_API_VERSION);
    if (rc != ONI_STATUS_OK)
        return fail("oniInitialize", rc);

    OniDeviceInfo *list = NULL;
    int count = 0;
    rc = oniGetDeviceList(&list, &count);
    if (rc != ONI_STATUS_OK)
        return fail("oniGetDeviceList", rc);
    printf("devices=%d\n", count);
    for (int i = 0; i < count; i++)
        printf("device.%d=%s|%s|%s|%04x:%04x\n", i, list[i].uri, list[i].vendor, list[i].name,
               list[i].usbVendorId, list[i].usbProductId);
    if (count < 1)
        return 3;
    char uri[ONI_MAX_STR];
    snprintf(uri, sizeof(uri), "%s", list[0].uri);
    oniReleaseDeviceList(list);

    OniDeviceHandle dev;
    rc = oniDeviceOpen(uri, &dev);
    if (rc != ONI_STATUS_OK)
        return fail("oniDeviceOpen", rc);

    char serial[ONI_MAX_STR] = {0};
    int size = sizeof(serial);
    if (oniDeviceGetProperty(dev, ONI_DEVICE_PROPERTY_SERIAL_NUMBER, serial, &size) == ONI_STATUS_OK)
        printf("serial=%s\n", serial);
    XnVersions ver;
    memset(&ver, 0, sizeof(ver));
    size = sizeof(ver);
    if (oniDeviceGetProperty(dev, XN_MODULE_PROPERTY_VERSION, &ver, &size) == ONI_STATUS_OK)
        printf("firmware=%u.%u.%u\nchip=%#x\n", ver.nMajor, ver.nMinor, ver.nBuild, ver.nChip);
    char fw[ONI_MAX_STR] = {0};
    size = sizeof(fw);
    if (oniDeviceGetProperty(dev, ONI_DEVICE_PROPERTY_FIRMWARE_VERSION, fw, &size) == ONI_STATUS_OK)
        printf("firmware_string=%s\n", fw);

    OniStreamHandle depth;
    rc = oniDeviceCreateStream(dev, ONI_SENSOR_DEPTH, &depth);
    if (rc != ONI_STATUS_OK)
        return fail("oniDeviceCreateStream", rc);
    OniVideoMode mode = {ONI_PIXEL_FORMAT_DEPTH_1_MM, width, height, fps};
    rc = oniStreamSetProperty(depth, ONI_STREAM_PROPERTY_VIDEO_MODE, &mode, sizeof(mode));
    if (rc != ONI_STATUS_OK)
        return fail("set video mode", rc);

    print_float(depth, "hfov", ONI_STREAM_PROPERTY_HORIZONTAL_FOV);
    print_float(depth, "vfov", ONI_STREAM_PROPERTY_VERTICAL_FOV);
    print_u64(depth, "zpd", XN_STREAM_PROPERTY_ZERO_PLANE_DISTANCE);
    print_double(depth, "zpps", XN_STREAM_PROPERTY_ZERO_PLANE_PIXEL_SIZE);
    print_double(depth, "lddis", XN_STREAM_PROPERTY_EMITTER_DCMOS_DISTANCE);
    print_u64(depth, "const_shift", XN_STREAM_PROPERTY_CONST_SHIFT);
    print_u64(depth, "param_coeff", XN_STREAM_PROPERTY_PARAM_COEFF);
    print_u64(depth, "shift_scale", XN_STREAM_PROPERTY_SHIFT_SCALE);
    print_u64(depth, "max_shift", XN_STREAM_PROPERTY_MAX_SHIFT);

    rc = oniStreamStart(depth);
    if (rc != ONI_STATUS_OK)
        return fail("oniStreamStart", rc);

    int got = 0;
    for (int tries = 0; got < frames && tries < frames * 4 + 20; tries++) {
        int index = -1;
        rc = oniWaitForAnyStream(&depth, 1, &index, 3000);
        if (rc != ONI_STATUS_OK) {
            fprintf(stderr, "wait: %d %s\n", (int)rc, oniGetExtendedError());
            continue;
        }
        OniFrame *f = NULL;
        rc = oniStreamReadFrame(depth, &f);
        if (rc != ONI_STATUS_OK)
            return fail("oniStreamReadFrame", rc);
        uint32_t hdr32[2] = {(uint32_t)f->width, (uint32_t)f->height};
        uint64_t ts = f->timestamp;
        int32_t idx = f->frameIndex;
        uint32_t bytes = (uint32_t)f->dataSize;
        fwrite(hdr32, 4, 2, out);
        fwrite(&ts, 8, 1, out);
        fwrite(&idx, 4, 1, out);
        fwrite(&bytes, 4, 1, out);
        fwrite(f->data, 1, bytes, out);
        oniFrameRelease(f);
        got++;
    }
    fclose(out);
    printf("frames=%d\n", got);

    oniStreamStop(depth);
    oniStreamDestroy(depth);
    oniDeviceClose(dev);
    oniShutdown();
    return got == frames ? 0 : 4;
}
