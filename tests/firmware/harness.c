/* Host test harness of generated/<model>/firmware/ (tests/test_firmware.py).
 *
 * Built with the firmware sources (with the packed API, for params_unpack), float
 * (default) or double (-DAMV_USE_DOUBLE),
 * under -fsanitize=address,undefined.  harness_model.h is written by the test:
 * it includes the model's controller header and maps it to the h_* names below,
 * and defines h_kernels() (every model kernel at one state, outputs printed).
 *
 *   harness cases    stdin: N, then N cases of
 *                      params[PARAMS_SIZE] (packed: gains, options, limits)
 *                      chi[NQ] dchi[NQ] gamma_r[NG] int_xy[2] int_z int_yaw
 *                      x_ed[6] dx_ed[6] has_rate u[NQ]
 *                    stdout, one line per case: rc, command (commands, gamma_r,
 *                      demand, base_accel, ddchi, dls_active, sigma_min, saturation), the
 *                      state after the step (gamma_r, int_xy, int_z, int_yaw),
 *                      then the kernel outputs (h_kernels).
 *   harness replay   stdin: T, x_ed[6], chi0[NQ], then T rows chi[NQ] dchi[NQ]
 *                    stdout, one line per period: rc, commands[NU]
 *                    (reset at chi0, then one ctrl_step per row: the controller
 *                    runs on its own state along a recorded trajectory).
 */
#include <stdio.h>
#include <string.h>

#include "harness_model.h"

static double rd(void)
{
    double x = 0.0;
    if (scanf("%lf", &x) != 1) {
        fprintf(stderr, "harness: short input\n");
        x = 0.0;
    }
    return x;
}

static void rdv(AMV_REAL* v, int n)
{
    int i;
    for (i = 0; i < n; ++i) v[i] = (AMV_REAL)rd();
}

void h_print(const AMV_REAL* v, int n)
{
    int i;
    for (i = 0; i < n; ++i) printf(" %.17g", (double)v[i]);
}

static int cases(void)
{
    h_params p;
    long ncase = (long)rd(), c;
    for (c = 0; c < ncase; ++c) {
        AMV_REAL pv[H_PARAMS_SIZE];
        h_ctrl_state st;
        h_measurement m;
        h_target t;
        h_command out;
        AMV_REAL u[H_NQ];
        int rc;
        memset(&out, 0, sizeof out);
        rdv(pv, H_PARAMS_SIZE);
        if (h_params_unpack(&p, pv, H_PARAMS_SIZE)) return 1;
        rdv(m.chi, H_NQ);
        rdv(m.dchi, H_NQ);
        rdv(st.gamma_r, H_NG);
        rdv(st.int_xy, 2);
        rdv(&st.int_z, 1);
        rdv(&st.int_yaw, 1);
        st.steps = 0;
        rdv(t.x_ed, 6);
        rdv(t.dx_ed, 6);
        t.has_rate = rd() != 0.0;
        rdv(u, H_NQ);
        rc = h_ctrl_step(&p, &st, &m, &t, &out);
        printf("%d", rc);
        h_print(out.commands, H_NU);
        h_print(out.gamma_r, H_NG);
        h_print(out.demand, 2);
        h_print(out.base_accel, 3);
        h_print(out.ddchi, H_NQ);
        printf(" %d", out.dls_active);
        h_print(&out.sigma_min, 1);
        printf(" %lu", out.saturation);
        h_print(st.gamma_r, H_NG);
        h_print(st.int_xy, 2);
        h_print(&st.int_z, 1);
        h_print(&st.int_yaw, 1);
        rc = h_kernels(&p, m.chi, m.dchi, u);
        printf(" %d\n", rc);
    }
    return 0;
}

static int replay(void)
{
    h_params p;
    h_ctrl_state st;
    h_measurement m;
    h_target t;
    h_command out;
    AMV_REAL chi0[H_NQ];
    long n = (long)rd(), k;
    int i;
    h_params_default(&p);
    rdv(t.x_ed, 6);
    for (i = 0; i < 6; ++i) t.dx_ed[i] = (AMV_REAL)0;
    t.has_rate = 0;
    rdv(chi0, H_NQ);
    h_ctrl_reset(&p, &st, chi0);
    for (k = 0; k < n; ++k) {
        int rc;
        rdv(m.chi, H_NQ);
        rdv(m.dchi, H_NQ);
        rc = h_ctrl_step(&p, &st, &m, &t, &out);
        printf("%d", rc);
        h_print(out.commands, H_NU);
        printf("\n");
    }
    return 0;
}

int main(int argc, char** argv)
{
    if (argc == 2 && strcmp(argv[1], "cases") == 0) return cases();
    if (argc == 2 && strcmp(argv[1], "replay") == 0) return replay();
    fprintf(stderr, "usage: harness cases|replay < input\n");
    return 2;
}
