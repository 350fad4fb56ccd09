/* Bare-metal test program: steps the firmware controller (float) over a recorded
 * closed-loop trajectory and prints, per period, the status ('-' for a negative one) and the commands as
 * the hex bit patterns of the floats (exact, no printf needed), via semihosting.
 * traj.h (written by tests/test_firmware.py) holds TRAJ_N, traj_x_ed[6],
 * traj_chi0[NQ], traj_meas[TRAJ_N][2 NQ] and the h_* names of the model.  With H_NR defined (a model
 * with rotors) the step is h_ctrl_step_rotors and each line also carries the H_NR rotor thrusts. */
#include <stdint.h>
#include <string.h>

#include "traj.h"

void semihost_write0(const char* s);

/* Marks for the instruction count (tests/test_firmware.py, QEMU exec trace). */
__attribute__((noinline)) void step_begin(void) { __asm__ volatile("" ::: "memory"); }
__attribute__((noinline)) void step_end(void) { __asm__ volatile("" ::: "memory"); }

/* Stack high-water mark: paint below the current stack pointer, scan after the run. */
#define PAINT_WORDS 8192u /* 32 kB */
#define PAINT 0xA5C3E17Bu

static uint32_t* stack_here(void)
{
    uint32_t* sp;
    __asm__ volatile("mov %0, sp" : "=r"(sp));
    return sp;
}

static char* put_hex(char* s, uint32_t v)
{
    int k;
    for (k = 7; k >= 0; --k) *s++ = "0123456789abcdef"[(v >> (4 * k)) & 0xFu];
    return s;
}

int main(void)
{
    static h_params p;
    static h_ctrl_state st;
    static h_measurement m;
    static h_target t;
    static h_command out;
#ifdef H_NR
    static AMV_REAL thrust[H_NR];
    unsigned long saturated;
    static char line[16 + 9 * (H_NU + H_NR)];
#else
    static char line[16 + 9 * H_NU];
#endif
    long k;
    int i, failures = 0;
    uint32_t *sp0 = stack_here() - 16, *w; /* keep clear of main's own frame */
    for (w = sp0 - PAINT_WORDS; w < sp0; ++w) *w = PAINT;
    h_params_default(&p);
#ifdef H_ATTITUDE
    p.attitude = H_ATTITUDE; /* [controller] attitude: 1 = "geometric" */
#endif
    for (i = 0; i < 6; ++i) {
        t.x_ed[i] = traj_x_ed[i];
        t.dx_ed[i] = AMV_R(0.0);
    }
    t.has_rate = 0;
    h_ctrl_reset(&p, &st, traj_chi0);
    for (k = 0; k < TRAJ_N; ++k) {
        char* s = line;
        int rc;
        for (i = 0; i < H_NQ; ++i) {
            m.chi[i] = traj_meas[k][i];
            m.dchi[i] = traj_meas[k][H_NQ + i];
        }
        step_begin();
#ifdef H_NR
        rc = h_ctrl_step_rotors(&p, &st, &m, &t, &out, thrust, &saturated);
#else
        rc = h_ctrl_step(&p, &st, &m, &t, &out);
#endif
        step_end();
        failures += rc < 0; /* a refused input (rc > 0) is an answer, not a failure */
        *s++ = rc < 0 ? '-' : (char)('0' + rc);
        for (i = 0; i < H_NU; ++i) {
            uint32_t bits;
            memcpy(&bits, &out.commands[i], sizeof bits);
            *s++ = ' ';
            s = put_hex(s, bits);
        }
#ifdef H_NR
        for (i = 0; i < H_NR; ++i) {
            uint32_t bits;
            memcpy(&bits, &thrust[i], sizeof bits);
            *s++ = ' ';
            s = put_hex(s, bits);
        }
#endif
        *s++ = '\n';
        *s = '\0';
        semihost_write0(line);
    }
    {
        char* s = line;
        uint32_t used;
        for (w = sp0 - PAINT_WORDS; w < sp0 && *w == PAINT; ++w) {
        }
        used = (uint32_t)(sp0 - w) * 4u;
        s[0] = 'S';
        s[1] = ' ';
        s = put_hex(s + 2, used);
        *s++ = '\n';
        *s = '\0';
        semihost_write0(line); /* "S <bytes of stack below main, hex>" */
    }
    semihost_write0("END\n");
    return failures != 0;
}
