#!/usr/bin/env python3
"""The cost of the native shell's per-step rollback snapshot (issue 26): fmi2DoStep saves the
kernel's state bytes before each step (kernel->save into a buffer kept by the instance) so that a
failed step, or one with a non-finite output, is rolled back.

    python benchmarks/native_snapshot.py [--steps N] [--repeat R] [--models M ...]

For each model (default the two-link plant, Fopid2 and FsmcTwoLink) a small C driver is compiled
with the kernel's sources (fobiped_fmu.native.toolchain.kernel_sources, the FMU's flags) and the
FMU's default parameters (the pythonfmu FMU's ParamSpec list, native.harness.flatten_parameters);
it runs N steps of h = 1 ms from the input start values (the plant: zero torque, a passive walk
reset every 400 steps, before it falls), wiggled a little each step, R times each
of: ``step`` (kernel->step alone), ``save+step`` (what fmi2DoStep does now) and ``save`` (the
snapshot alone), and prints the median per step (ns) and the state size (bytes). The snapshot
cost is ``save``; its share is save / step.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))

DRIVER = r"""
#define _POSIX_C_SOURCE 200809L
#include "fob_kernel.h"
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
extern const fob_kernel KERNEL;
#ifdef ROBOT
extern const struct fob_robot ROBOT;
#endif
static double now(void) { struct timespec ts; clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts); return ts.tv_sec + 1e-9 * ts.tv_nsec; }
static int cmp(const void *a, const void *b) { double x = *(const double *)a, y = *(const double *)b; return (x > y) - (x < y); }
int main(int argc, char **argv)
{
    FILE *f = fopen(argv[1], "r");
    long steps = atol(argv[2]);
    int repeat = atoi(argv[3]);
    long reset_every = atol(argv[4]);
    fob_dims d;
    memset(&d, 0, sizeof d);
#ifdef ROBOT
    d.robot = &ROBOT;
#endif
    if (fscanf(f, "%d %d %d %d %d %d %d", &d.n_preal, &d.n_pint, &d.n_pstr, &d.n_ureal, &d.n_uint, &d.n_yreal, &d.n_yint) != 7) return 2;
    double *pr = calloc(d.n_preal + 1, sizeof *pr), *u = calloc(d.n_ureal + 1, sizeof *u), *y = calloc(d.n_yreal + 1, sizeof *y);
    int *pi = calloc(d.n_pint + 1, sizeof *pi), *ui = calloc(d.n_uint + 1, sizeof *ui), *yi = calloc(d.n_yint + 1, sizeof *yi);
    const char **ps = calloc(d.n_pstr + 1, sizeof *ps);
    for (int i = 0; i < d.n_preal; i++) if (fscanf(f, "%lf", &pr[i]) != 1) return 2;
    for (int i = 0; i < d.n_pint; i++) if (fscanf(f, "%d", &pi[i]) != 1) return 2;
    for (int i = 0; i < d.n_pstr; i++) ps[i] = "";
    for (int i = 0; i < d.n_ureal; i++) if (fscanf(f, "%lf", &u[i]) != 1) return 2;
    for (int i = 0; i < d.n_uint; i++) if (fscanf(f, "%d", &ui[i]) != 1) return 2;
    fclose(f);
    const fob_kernel *K = &KERNEL;
    void *k = NULL;
    fob_msg msg;
    if (K->create(&k, &d, pr, pi, (const char *const *)ps, &msg) != FOB_OK) { fprintf(stderr, "create: %s\n", msg.text); return 3; }
    size_t n = K->state_size(k);
    unsigned char *snap = malloc(n ? n : 1);
    double *u0 = malloc(sizeof(double) * (d.n_ureal + 1));
    memcpy(u0, u, sizeof(double) * d.n_ureal);
    double *res[3];
    for (int m = 0; m < 3; m++) res[m] = malloc(sizeof(double) * repeat);
    volatile unsigned sink = 0;
    for (int r = 0; r < repeat; r++)
        for (int mode = 0; mode < 3; mode++) {   /* 0 step, 1 save+step, 2 save */
            K->reset(k);
            double t0 = now();
            for (long s = 0; s < steps; s++) {
                if (reset_every && s % reset_every == 0) K->reset(k);
                for (int i = 0; i < d.n_ureal; i++) u[i] = u0[i] + 1e-3 * sin(0.01 * (double)s + i);
                if (mode >= 1) {   /* as fmi2DoStep: the buffer grows with the state (a growing memory) */
                    size_t sn = K->state_size(k);
                    if (sn > n) { snap = realloc(snap, sn); n = sn; }
                    K->save(k, snap);
                }
                if (mode <= 1) K->step(k, s * 1e-3, 1e-3, u, ui, &msg);
                sink += snap[0];
            }
            res[mode][r] = (now() - t0) / steps * 1e9;
        }
    for (int m = 0; m < 3; m++) qsort(res[m], repeat, sizeof(double), cmp);
    printf("%zu %.1f %.1f %.1f\n", n, res[0][repeat / 2], res[1][repeat / 2], res[2][repeat / 2]);
    (void)sink;
    K->destroy(k);
    return 0;
}
"""


def run(model: str, steps: int, repeat: int) -> tuple[int, float, float, float]:
    from fobiped_fmu.native import toolchain
    from fobiped_fmu.native.build import FMU_FLAGS
    from fobiped_fmu.native.harness import flatten_parameters
    from fobiped_fmu.native.modeldesc import interface
    itf = interface(model)
    preal, pint, _ = flatten_parameters(itf, {})
    c = itf.counts
    ureal = [float(v.start) for v in itf.variables if v.store == "ureal"]
    reset_every = 0
    if itf.kernel == "hybrid_plant":   # a passive walk down the slope (no torque), reset before it falls (0.53 s)
        ureal = [0.0] * len(ureal)
        reset_every = 400
    uint = [int(v.start) for v in itf.variables if v.store == "uint"]
    srcs = toolchain.kernel_sources(itf.kernel, itf.robot)
    robot = f"fob_robot_{itf.robot}" if any(p.name == f"{itf.robot}.c" and p.parent.name == "generated" for p in srcs) else None
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        (tmp / "driver.c").write_text(DRIVER)
        (tmp / "params.txt").write_text(
            " ".join(str(c[s]) for s in ("preal", "pint", "pstr", "ureal", "uint", "yreal", "yint")) + "\n"
            + " ".join(repr(float(x)) for x in preal) + "\n" + " ".join(str(int(x)) for x in pint) + "\n"
            + " ".join(repr(x) for x in ureal) + "\n" + " ".join(str(x) for x in uint) + "\n")
        flags = [f for f in FMU_FLAGS if f not in ("-shared", "-fPIC", "-fvisibility=hidden")]
        cmd = (toolchain.find_compiler().split() + flags + [f"-I{toolchain.INCLUDE_DIR}", f"-DKERNEL=fob_kernel_{itf.kernel}"]
               + ([f"-DROBOT={robot}"] if robot else []) + [str(p) for p in srcs] + [str(tmp / "driver.c"), "-o",
                                                                                   str(tmp / "drv"), "-lm"])
        subprocess.run(cmd, check=True, capture_output=True, text=True)
        out = subprocess.run([str(tmp / "drv"), str(tmp / "params.txt"), str(steps), str(repeat), str(reset_every)], check=True,
                             capture_output=True, text=True).stdout.split()
    return int(out[0]), float(out[1]), float(out[2]), float(out[3])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--models", nargs="+", default=["TwoLinkWalker", "Fopid2", "FsmcTwoLink"])
    a = ap.parse_args(argv)
    print(f"{'model':22s} {'state bytes':>11s} {'step ns':>9s} {'save+step ns':>13s} {'save ns':>8s} {'share':>6s}")
    for m in a.models:
        n, step, both, save = run(m, a.steps, a.repeat)
        print(f"{m:22s} {n:11d} {step:9.1f} {both:13.1f} {save:8.1f} {save / step:6.1%}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
