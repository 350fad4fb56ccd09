/* Processor-in-the-loop program: the firmware controller on the Cortex-M4F (mps2-an386 under QEMU),
 * one control period per measurement frame from the host, in lockstep (docs/pil.md).
 *
 * pil_config.h is written by amv_codegen.pil.frame for one model from the contract: the model's
 * controller header, the sizes, the frame types, the payload offsets and the link flags, so the
 * host and this program read the same layout.  Frames: sync (2), type, flags, seq (u16 LE),
 * length in bytes (u16 LE), payload (4-byte words, little endian), CRC-16/CCITT-FALSE (u16 LE)
 * over type .. payload.
 *
 *   HELLO  (host)   params[PARAMS_SIZE], chi0[NQ]  -> params_unpack, ctrl_reset; READY
 *   MEAS   (host)   chi[NQ], dchi[NQ], target[TARGET_SIZE]  -> one ctrl_step (ctrl_step_rotors with
 *                   rotors), timed by SysTick; CMD
 *   BYE    (host)   -> STATS (painted-stack high-water mark, step timing extremes)
 *
 * A frame with a bad CRC, an unknown type or a wrong length is answered by a CMD carrying the
 * firmware's own safe command (ctrl_step on a refused measurement: the controller state does not
 * change) and the link flag saying why; a measurement whose seq is not the previous one + 1 is
 * flown and flagged (a frame was lost on the way). */
#include <math.h>
#include <stdint.h>
#include <string.h>

#include "cmsdk_uart.h"
#include "pil_config.h"

/* SysTick (ARMv7-M ARM B3.3): 24-bit down counter on the processor clock (CLKSOURCE = 1). */
#define SYST_CSR (*(volatile uint32_t*)0xE000E010u)
#define SYST_RVR (*(volatile uint32_t*)0xE000E014u)
#define SYST_CVR (*(volatile uint32_t*)0xE000E018u)

/* Stack high-water mark: paint below the stack pointer at start, scan at BYE. */
#define PAINT_WORDS 8192u /* 32 kB */
#define PAINT 0xA5C3E17Bu

#define FRAME_MAX (PIL_HEADER_BYTES + 4u * PIL_MAX_WORDS + PIL_CRC_BYTES)

static uint8_t rx[FRAME_MAX];
static uint8_t tx[FRAME_MAX];
static uint32_t* paint_lo;
static uint32_t* paint_hi;

static pil_params params;
static pil_ctrl_state state;
static pil_target target;
static pil_command out;
static int have_params;
#if PIL_NR > 0
static AMV_REAL thrust[PIL_NR];
static unsigned long rotor_saturated;
#endif

static uint16_t crc16(const uint8_t* d, uint32_t n)
{
    uint16_t c = 0xFFFFu;
    uint32_t i;
    int b;
    for (i = 0; i < n; ++i) {
        c ^= (uint16_t)((uint16_t)d[i] << 8);
        for (b = 0; b < 8; ++b) c = (uint16_t)((c & 0x8000u) ? (uint16_t)(c << 1) ^ 0x1021u : (uint16_t)(c << 1));
    }
    return c;
}

static uint32_t stack_here(void)
{
    uint32_t sp;
    __asm__ volatile("mov %0, sp" : "=r"(sp));
    return sp;
}

static void words_f(AMV_REAL* dst, const uint8_t* payload, uint32_t k, uint32_t n)
{
    uint32_t i;
    for (i = 0; i < n; ++i) {
        float f;
        memcpy(&f, payload + 4u * (k + i), 4u);
        dst[i] = (AMV_REAL)f;
    }
}

static void put_u(uint32_t k, uint32_t v) { memcpy(tx + PIL_HEADER_BYTES + 4u * k, &v, 4u); }

static void put_f(uint32_t k, const AMV_REAL* v, uint32_t n)
{
    uint32_t i;
    for (i = 0; i < n; ++i) {
        float f = (float)v[i];
        memcpy(tx + PIL_HEADER_BYTES + 4u * (k + i), &f, 4u);
    }
}

static void send(uint8_t type, uint16_t seq, uint32_t words)
{
    uint32_t len = 4u * words;
    uint16_t c;
    tx[0] = PIL_SYNC0;
    tx[1] = PIL_SYNC1;
    tx[2] = type;
    tx[3] = 0u;
    tx[4] = (uint8_t)(seq & 0xFFu);
    tx[5] = (uint8_t)(seq >> 8);
    tx[6] = (uint8_t)(len & 0xFFu);
    tx[7] = (uint8_t)(len >> 8);
    c = crc16(tx + 2, PIL_HEADER_BYTES - 2u + len);
    tx[PIL_HEADER_BYTES + len] = (uint8_t)(c & 0xFFu);
    tx[PIL_HEADER_BYTES + len + 1u] = (uint8_t)(c >> 8);
    uart_write(tx, PIL_HEADER_BYTES + len + PIL_CRC_BYTES);
}

static uint32_t expected_words(uint8_t type)
{
    switch (type) {
    case PIL_T_HELLO: return PIL_HELLO_WORDS;
    case PIL_T_MEAS: return PIL_MEAS_WORDS;
    case PIL_T_BYE: return PIL_BYE_WORDS;
    default: return 0xFFFFFFFFu;
    }
}

/* The next frame: its type and seq; 0 or the link flag of what was wrong with it. */
static uint32_t receive(uint8_t* type, uint16_t* seq)
{
    uint32_t len, i;
    uint16_t got;
    uint8_t b = uart_get();
    for (;;) { /* hunt for the sync pair */
        while (b != PIL_SYNC0) b = uart_get();
        b = uart_get();
        if (b == PIL_SYNC1) break;
    }
    rx[0] = PIL_SYNC0;
    rx[1] = PIL_SYNC1;
    for (i = 2; i < PIL_HEADER_BYTES; ++i) rx[i] = uart_get();
    *type = rx[2];
    *seq = (uint16_t)(rx[4] | (rx[5] << 8));
    len = (uint32_t)rx[6] | ((uint32_t)rx[7] << 8);
    /* the length must be the type's: a corrupted length never makes the program wait for bytes that
     * are not coming (nor swallow the next frame) */
    if (len != 4u * expected_words(*type)) return PIL_FLAG_FRAMING;
    for (i = 0; i < len + PIL_CRC_BYTES; ++i) rx[PIL_HEADER_BYTES + i] = uart_get();
    got = (uint16_t)(rx[PIL_HEADER_BYTES + len] | (rx[PIL_HEADER_BYTES + len + 1u] << 8));
    return crc16(rx + 2, PIL_HEADER_BYTES - 2u + len) == got ? 0u : PIL_FLAG_CRC;
}

static int step(const pil_measurement* m)
{
#if PIL_NR > 0
    return pil_ctrl_step_rotors(&params, &state, m, &target, &out, thrust, &rotor_saturated);
#else
    return pil_ctrl_step(&params, &state, m, &target, &out);
#endif
}

/* The firmware's safe command: ctrl_step on a measurement it refuses (status BAD_MEASUREMENT, state unchanged). */
static int safe_command(void)
{
    static pil_measurement refused;
    uint32_t i;
    for (i = 0; i < PIL_NQ; ++i) {
        refused.chi[i] = (AMV_REAL)NAN;
        refused.dchi[i] = AMV_R(0.0);
    }
    return step(&refused);
}

static void put_command(int status, uint32_t flags, uint32_t ticks)
{
    AMV_REAL packed[PIL_OUTPUT_SIZE > PIL_STATE_SIZE ? PIL_OUTPUT_SIZE : PIL_STATE_SIZE];
    put_u(PIL_CMD_STATUS, (uint32_t)status);
    put_u(PIL_CMD_LINK_FLAGS, flags);
    put_u(PIL_CMD_TICKS, ticks);
    pil_command_pack(&out, packed);
    put_f(PIL_CMD_OUTPUT, packed, PIL_OUTPUT_SIZE);
    pil_ctrl_state_pack(&state, packed);
    put_f(PIL_CMD_STATE, packed, PIL_STATE_SIZE);
#if PIL_NR > 0
    put_f(PIL_CMD_THRUST, thrust, PIL_NR);
    put_u(PIL_CMD_ROTOR_SATURATED, (uint32_t)rotor_saturated);
#endif
}

int main(void)
{
    static pil_measurement m;
    static AMV_REAL packed_target[PIL_TARGET_SIZE];
    uint32_t* w;
    uint32_t max_ticks = 0u, min_ticks = 0xFFFFFFFFu, frames_ok = 0u, frames_bad = 0u;
    uint16_t expect = 0u;
    paint_hi = (uint32_t*)(stack_here() & ~3u) - 16; /* keep clear of main's own frame */
    paint_lo = paint_hi - PAINT_WORDS;
    for (w = paint_lo; w < paint_hi; ++w) *w = PAINT;
    uart_init();
    SYST_RVR = 0x00FFFFFFu;
    SYST_CVR = 0u;
    SYST_CSR = 0x5u; /* enabled, processor clock, no interrupt */
    for (;;) {
        uint8_t type;
        uint16_t seq;
        uint32_t flags = receive(&type, &seq);
        const uint8_t* payload = rx + PIL_HEADER_BYTES;
        if (flags || (type == PIL_T_MEAS && !have_params)) {
            int rc = -2; /* BAD_ARGUMENT: no parameters yet */
            ++frames_bad;
            if (!flags) flags = PIL_FLAG_FRAMING;
            memset(&out, 0, sizeof out);
            if (have_params) rc = safe_command();
            put_command(rc, flags, 0u);
            send(PIL_T_CMD, seq, PIL_CMD_WORDS);
            continue;
        }
        ++frames_ok;
        if (type == PIL_T_HELLO) {
            static AMV_REAL pv[PIL_PARAMS_SIZE];
            static AMV_REAL chi0[PIL_NQ];
            int rc;
            words_f(pv, payload, PIL_HELLO_PARAMS, PIL_PARAMS_SIZE);
            words_f(chi0, payload, PIL_HELLO_CHI0, PIL_NQ);
            rc = pil_params_unpack(&params, pv, PIL_PARAMS_SIZE);
            have_params = rc == 0;
            memset(&out, 0, sizeof out);
            if (have_params) {
                pil_ctrl_reset(&params, &state, chi0);
                for (rc = 0; rc < 6; ++rc) target.x_ed[rc] = target.dx_ed[rc] = AMV_R(0.0);
                target.has_rate = 0;
                rc = safe_command(); /* the command a lost frame gets on the host: the same safe command */
                rc = rc == 1 ? 0 : -1;
            }
            put_command(rc, 0u, 0u);
            send(PIL_T_READY, seq, PIL_CMD_WORDS);
            expect = (uint16_t)(seq + 1u);
        } else if (type == PIL_T_MEAS) {
            uint32_t t0, t1, ticks;
            int rc;
            if (seq != expect) flags |= PIL_FLAG_SEQ_GAP;
            expect = (uint16_t)(seq + 1u);
            words_f(m.chi, payload, PIL_MEAS_CHI, PIL_NQ);
            words_f(m.dchi, payload, PIL_MEAS_DCHI, PIL_NQ);
            words_f(packed_target, payload, PIL_MEAS_TARGET, PIL_TARGET_SIZE);
            pil_target_unpack(&target, packed_target);
            t0 = SYST_CVR;
            rc = step(&m);
            t1 = SYST_CVR;
            ticks = (t0 - t1) & 0x00FFFFFFu; /* a down counter; one step is far below its 2^24 period */
            if (ticks > max_ticks) max_ticks = ticks;
            if (ticks < min_ticks) min_ticks = ticks;
            put_command(rc, flags, ticks);
            send(PIL_T_CMD, seq, PIL_CMD_WORDS);
        } else { /* BYE */
            for (w = paint_lo; w < paint_hi && *w == PAINT; ++w) {
            }
            put_u(PIL_STATS_STACK_BYTES, (uint32_t)(paint_hi - w) * 4u);
            put_u(PIL_STATS_MAX_TICKS, max_ticks);
            put_u(PIL_STATS_MIN_TICKS, min_ticks);
            put_u(PIL_STATS_FRAMES_OK, frames_ok);
            put_u(PIL_STATS_FRAMES_BAD, frames_bad);
            send(PIL_T_STATS, seq, PIL_STATS_WORDS);
        }
    }
}
