/* The baseline `tools bench edge` holds the unit's PS1080 unpacker against: plain C loops over
 * a whole frame's bytes, one group per step (8 pixels from 11 bytes, 2 from 3, 1 from 2), as a
 * C driver would write them; built with -O3 by tools/build.rs. */
#include <stddef.h>
#include <stdint.h>

#define NO_SHIFT 2047

static inline uint16_t clamp(uint16_t v) { return v > NO_SHIFT ? NO_SHIFT : v; }

void bench_unpack11_c(const uint8_t *in, size_t groups, uint16_t *out) {
    for (size_t g = 0; g < groups; g++, in += 11, out += 8) {
        out[0] = (uint16_t)((in[0] << 3) | (in[1] >> 5));
        out[1] = (uint16_t)(((in[1] & 0x1f) << 6) | (in[2] >> 2));
        out[2] = (uint16_t)(((in[2] & 0x03) << 9) | (in[3] << 1) | (in[4] >> 7));
        out[3] = (uint16_t)(((in[4] & 0x7f) << 4) | (in[5] >> 4));
        out[4] = (uint16_t)(((in[5] & 0x0f) << 7) | (in[6] >> 1));
        out[5] = (uint16_t)(((in[6] & 0x01) << 10) | (in[7] << 2) | (in[8] >> 6));
        out[6] = (uint16_t)(((in[8] & 0x3f) << 5) | (in[9] >> 3));
        out[7] = (uint16_t)(((in[9] & 0x07) << 8) | in[10]);
    }
}

void bench_unpack12_c(const uint8_t *in, size_t groups, uint16_t *out) {
    for (size_t g = 0; g < groups; g++, in += 3, out += 2) {
        out[0] = clamp((uint16_t)((in[0] << 4) | (in[1] >> 4)));
        out[1] = clamp((uint16_t)(((in[1] & 0x0f) << 8) | in[2]));
    }
}

void bench_unpack16_c(const uint8_t *in, size_t pixels, uint16_t *out) {
    for (size_t i = 0; i < pixels; i++, in += 2) {
        out[i] = clamp((uint16_t)(in[0] | (in[1] << 8)));
    }
}
