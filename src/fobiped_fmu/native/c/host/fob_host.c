/* fob_host.c -- a tiny FMI 2.0 co-simulation host in C99 for the native FMUs' tests (no Python).
 *
 *   fob_host PLAN [INPUTS]
 *
 * PLAN is a text file, one directive per line:
 *   so <path of the FMU's shared library>     guid <GUID>       name <instance name>
 *   steps <N>      h <step size>      t0 <start time>
 *   param <vr> <R|I|B> <value>        set in Initialization Mode
 *   in <vr> <R|I|B>                   an input: its values per step come from INPUTS
 *   out <vr> <R|I|B> <name>           an output printed as a CSV column
 *   cycles <N>                        afterwards, N instantiate/init/10 steps/free cycles; prints the
 *                                     RSS growth per cycle (kB) on stderr as "RSS_PER_CYCLE_KB <x>"
 *   maps                              print the mapped files whose path contains "libpython" on stderr
 *                                     ("MAPS: ..." lines) and "LIBPYTHON_MAPPED <0|1>"
 *                                     (libpython)
 * INPUTS (optional): one line per step with the values of the `in` variables (space or comma
 * separated); when it has fewer lines than steps the last line is held (no file: start values).
 *
 * Prints on stdout: "time,<out names>" then one row at t0 (after initialisation) and one after each
 * step, numbers as %.17g. Exit status: 0 ok, 2 usage / load error, 3 an FMI call failed (the status
 * and the FMU's log are on stderr).
 */
#define _POSIX_C_SOURCE 200809L
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

#define MAXV 512

typedef struct {
    unsigned vr;
    char type;
    char name[128];
    double value;
} var_t;

typedef struct {
    char so[4096], guid[128], name[128];
    long steps, cycles;
    double h, t0;
    int maps;
    int n_param, n_in, n_out;
    var_t param[MAXV], in[MAXV], out[MAXV];
} plan_t;

typedef struct {
    fmi2InstantiateTYPE *instantiate;
    fmi2FreeInstanceTYPE *free_instance;
    fmi2SetupExperimentTYPE *setup;
    fmi2EnterInitializationModeTYPE *enter;
    fmi2ExitInitializationModeTYPE *exit_;
    fmi2TerminateTYPE *terminate;
    fmi2SetRealTYPE *set_real;
    fmi2SetIntegerTYPE *set_integer;
    fmi2SetBooleanTYPE *set_boolean;
    fmi2GetRealTYPE *get_real;
    fmi2GetIntegerTYPE *get_integer;
    fmi2GetBooleanTYPE *get_boolean;
    fmi2DoStepTYPE *do_step;
} api_t;

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status, fmi2String category,
                   fmi2String message, ...)
{
    (void)env;
    va_list ap;
    va_start(ap, message);
    fprintf(stderr, "[%d %s] %s: ", (int)status, category ? category : "", name ? name : "");
    vfprintf(stderr, message ? message : "", ap);
    fputc('\n', stderr);
    va_end(ap);
}

static void *sym(void *lib, const char *name)
{
    void *p = dlsym(lib, name);
    if (!p) {
        fprintf(stderr, "fob_host: %s not exported (%s)\n", name, dlerror());
        exit(2);
    }
    return p;
}

static int read_plan(const char *path, plan_t *p)
{
    FILE *f = fopen(path, "r");
    if (!f) return 0;
    char line[8192];
    memset(p, 0, sizeof *p);
    strcpy(p->name, "fob_host");
    p->h = 1e-3;
    while (fgets(line, sizeof line, f)) {
        char key[32] = "";
        if (sscanf(line, "%31s", key) != 1) continue;
        const char *rest = line + strlen(key);
        while (*rest == ' ') rest++;
        var_t v;
        memset(&v, 0, sizeof v);
        if (!strcmp(key, "so")) {
            sscanf(rest, "%4095[^\n]", p->so);
        } else if (!strcmp(key, "guid")) {
            sscanf(rest, "%127s", p->guid);
        } else if (!strcmp(key, "name")) {
            sscanf(rest, "%127s", p->name);
        } else if (!strcmp(key, "steps")) {
            p->steps = strtol(rest, NULL, 10);
        } else if (!strcmp(key, "cycles")) {
            p->cycles = strtol(rest, NULL, 10);
        } else if (!strcmp(key, "h")) {
            p->h = strtod(rest, NULL);
        } else if (!strcmp(key, "t0")) {
            p->t0 = strtod(rest, NULL);
        } else if (!strcmp(key, "maps")) {
            p->maps = 1;
        } else if (!strcmp(key, "param") && p->n_param < MAXV && sscanf(rest, "%u %c %lf", &v.vr, &v.type, &v.value) == 3) {
            p->param[p->n_param++] = v;
        } else if (!strcmp(key, "in") && p->n_in < MAXV && sscanf(rest, "%u %c", &v.vr, &v.type) == 2) {
            p->in[p->n_in++] = v;
        } else if (!strcmp(key, "out") && p->n_out < MAXV && sscanf(rest, "%u %c %127s", &v.vr, &v.type, v.name) == 3) {
            p->out[p->n_out++] = v;
        } else {
            fprintf(stderr, "fob_host: bad plan line: %s", line);
            fclose(f);
            return 0;
        }
    }
    fclose(f);
    return p->so[0] && p->guid[0];
}

static int set_var(const api_t *a, fmi2Component c, const var_t *v, double x)
{
    fmi2ValueReference vr = v->vr;
    if (v->type == 'R') return a->set_real(c, &vr, 1, &x);
    fmi2Integer i = (fmi2Integer)x;
    if (v->type == 'I') return a->set_integer(c, &vr, 1, &i);
    fmi2Boolean b = x != 0.0;
    return a->set_boolean(c, &vr, 1, &b);
}

static int get_var(const api_t *a, fmi2Component c, const var_t *v, double *x)
{
    fmi2ValueReference vr = v->vr;
    int st;
    if (v->type == 'R') return a->get_real(c, &vr, 1, x);
    if (v->type == 'I') {
        fmi2Integer i = 0;
        st = a->get_integer(c, &vr, 1, &i);
        *x = i;
        return st;
    }
    fmi2Boolean b = 0;
    st = a->get_boolean(c, &vr, 1, &b);
    *x = b ? 1.0 : 0.0;
    return st;
}

#define CHECK(call)                                                                  \
    do {                                                                             \
        int st_ = (call);                                                            \
        if (st_ != fmi2OK) {                                                         \
            fprintf(stderr, "fob_host: %s returned status %d\n", #call, st_);       \
            return 3;                                                                \
        }                                                                            \
    } while (0)

static void print_row(const api_t *a, fmi2Component c, const plan_t *p, double t)
{
    printf("%.17g", t);
    for (int i = 0; i < p->n_out; i++) {
        double x = 0.0;
        get_var(a, c, &p->out[i], &x);
        printf(",%.17g", x);
    }
    printf("\n");
}

static long rss_kb(void)
{
    FILE *f = fopen("/proc/self/statm", "r");
    long pages = 0, resident = 0;
    if (!f) return 0;
    if (fscanf(f, "%ld %ld", &pages, &resident) != 2) resident = 0;
    fclose(f);
    return resident * 4; /* 4 kB pages */
}

static int init(const api_t *a, fmi2Component c, const plan_t *p)
{
    CHECK(a->setup(c, fmi2False, 0.0, p->t0, fmi2False, 0.0));
    CHECK(a->enter(c));
    for (int i = 0; i < p->n_param; i++) CHECK(set_var(a, c, &p->param[i], p->param[i].value));
    CHECK(a->exit_(c));
    return 0;
}

int main(int argc, char **argv)
{
    if (argc < 2) {
        fprintf(stderr, "usage: fob_host PLAN [INPUTS]\n");
        return 2;
    }
    static plan_t plan;
    plan_t *p = &plan;
    if (!read_plan(argv[1], p)) {
        fprintf(stderr, "fob_host: cannot read plan %s\n", argv[1]);
        return 2;
    }
    FILE *inputs = argc > 2 ? fopen(argv[2], "r") : NULL;
    if (argc > 2 && !inputs) {
        fprintf(stderr, "fob_host: cannot open inputs %s\n", argv[2]);
        return 2;
    }
    void *lib = dlopen(p->so, RTLD_NOW | RTLD_LOCAL);
    if (!lib) {
        fprintf(stderr, "fob_host: dlopen failed: %s\n", dlerror());
        return 2;
    }
    api_t a;
    *(void **)&a.instantiate = sym(lib, "fmi2Instantiate");
    *(void **)&a.free_instance = sym(lib, "fmi2FreeInstance");
    *(void **)&a.setup = sym(lib, "fmi2SetupExperiment");
    *(void **)&a.enter = sym(lib, "fmi2EnterInitializationMode");
    *(void **)&a.exit_ = sym(lib, "fmi2ExitInitializationMode");
    *(void **)&a.terminate = sym(lib, "fmi2Terminate");
    *(void **)&a.set_real = sym(lib, "fmi2SetReal");
    *(void **)&a.set_integer = sym(lib, "fmi2SetInteger");
    *(void **)&a.set_boolean = sym(lib, "fmi2SetBoolean");
    *(void **)&a.get_real = sym(lib, "fmi2GetReal");
    *(void **)&a.get_integer = sym(lib, "fmi2GetInteger");
    *(void **)&a.get_boolean = sym(lib, "fmi2GetBoolean");
    *(void **)&a.do_step = sym(lib, "fmi2DoStep");

    fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
    fmi2Component c = a.instantiate(p->name, fmi2CoSimulation, p->guid, "", &cb, fmi2False, fmi2False);
    if (!c) {
        fprintf(stderr, "fob_host: fmi2Instantiate returned NULL\n");
        return 3;
    }
    if (init(&a, c, p)) return 3;
    printf("time");
    for (int i = 0; i < p->n_out; i++) printf(",%s", p->out[i].name);
    printf("\n");
    print_row(&a, c, p, p->t0);
    static double u[MAXV];
    for (int i = 0; i < p->n_in; i++) { /* start values: as the FMU holds them */
        if (get_var(&a, c, &p->in[i], &u[i]) != fmi2OK) return 3;
    }
    char line[65536];
    double t = p->t0;
    for (long k = 0; k < p->steps; k++) {
        if (inputs && fgets(line, sizeof line, inputs)) {
            char *s = line;
            for (int i = 0; i < p->n_in; i++) {
                char *end;
                u[i] = strtod(s, &end);
                if (end == s) break;
                s = end;
                while (*s == ',' || *s == ' ' || *s == '\t') s++;
            }
        }
        for (int i = 0; i < p->n_in; i++) CHECK(set_var(&a, c, &p->in[i], u[i]));
        CHECK(a.do_step(c, t, p->h, fmi2True));
        t = p->t0 + (double)(k + 1) * p->h;
        print_row(&a, c, p, t);
    }
    CHECK(a.terminate(c));
    a.free_instance(c);
    if (inputs) fclose(inputs);

    if (p->cycles > 0) {
        long r0 = 0;
        long warm = p->cycles / 10 + 1;
        for (long n = 0; n < warm + p->cycles; n++) {
            if (n == warm) r0 = rss_kb();
            fmi2Component d = a.instantiate("cycle", fmi2CoSimulation, p->guid, "", &cb, fmi2False, fmi2False);
            if (!d || init(&a, d, p)) return 3;
            for (int k = 0; k < 10; k++) {
                for (int i = 0; i < p->n_in; i++) CHECK(set_var(&a, d, &p->in[i], u[i]));
                CHECK(a.do_step(d, p->t0 + k * p->h, p->h, fmi2True));
            }
            CHECK(a.terminate(d));
            a.free_instance(d);
        }
        fprintf(stderr, "RSS_PER_CYCLE_KB %.6f\n", (double)(rss_kb() - r0) / (double)p->cycles);
    }
    if (p->maps) {
        FILE *m = fopen("/proc/self/maps", "r");
        int found = 0;
        while (m && fgets(line, sizeof line, m)) {
            if (strstr(line, "libpython")) {
                found = 1;
                fprintf(stderr, "MAPS: %s", line);
            }
        }
        if (m) fclose(m);
        fprintf(stderr, "LIBPYTHON_MAPPED %d\n", found);
    }
    dlclose(lib);
    return 0;
}
