"""host/cbuild.build_c: one cached cffi build for any C, its declarations cut from the header itself."""
from host.cbuild import build_c, cdef_of

HEADER = r"""
#ifndef DEMO_H
#define DEMO_H
#include <stdbool.h>
#include <stdint.h>
#define DEMO_N 4u            /* a count: an integer macro */
#define DEMO_NEG (-3)
#define DEMO_SCALE 1.5f      /* not an integer: left out */
#define DEMO_NAME "demo"     /* neither */
#define DEMO_TWICE(x) ((x) * 2)
typedef struct { uint32_t a[DEMO_N]; bool ok; } demo_t;
typedef enum { DEMO_A = 1, DEMO_B } demo_e;
#if DEMO_N > 2
static inline uint32_t demo_sum(const demo_t *d)
{
    uint32_t s = 0;
    for (uint32_t i = 0; i < DEMO_N; i++) { s += d->a[i]; }
    return d->ok ? s : 0u;   /* "}" in a comment or ';' in a "string;}" change nothing */
}
#else
static inline uint32_t demo_sum(const demo_t *d) { (void)d; return 0u; }
#endif
int demo_extern(int x);
#endif
"""


def test_the_declarations_are_cut_from_the_header_and_a_change_rebuilds(tmp_path, monkeypatch):
    monkeypatch.setenv("ABCDEPTH_BUILD", str(tmp_path / "build"))
    h, c = tmp_path / "demo.h", tmp_path / "demo.c"
    h.write_text(HEADER)
    c.write_text('#include "demo.h"\nint demo_extern(int x) { return x + 1; }\n')
    flags = ["-std=c99", "-Wall", "-Wextra", "-Werror"]
    cdef = cdef_of([h], flags)
    assert "uint32_t demo_sum(const demo_t *d);" in cdef and "#define DEMO_N ..." in cdef
    assert "DEMO_SCALE" not in cdef and "DEMO_NAME" not in cdef and "DEMO_TWICE" not in cdef
    assert "int8_t" not in cdef                                  # nothing of what the header includes
    mod = build_c("demo", h, [c], flags)
    ffi, lib = mod.ffi, mod.lib
    assert (lib.DEMO_N, lib.DEMO_NEG, lib.DEMO_A, lib.DEMO_B) == (4, -3, 1, 2)
    d = ffi.new("demo_t *", {"a": [1, 2, 3, 4], "ok": True})
    assert lib.demo_sum(d) == 10 and lib.demo_extern(41) == 42
    assert build_c("demo", h, [c], flags) is mod                  # the same inputs: the same module
    h.write_text(HEADER.replace("#define DEMO_N 4u", "#define DEMO_N 2u"))
    mod2 = build_c("demo", h, [c], flags)                         # another header: another build (the #else)
    assert mod2 is not mod and mod2.lib.DEMO_N == 2 and mod2.lib.demo_sum(mod2.ffi.new("demo_t *")) == 0


def test_a_header_given_as_text_with_its_definitions():
    mod = build_c("demo_text", "#include <stdint.h>\nstatic uint32_t twice(uint32_t x) { return 2u * x; }\n",
                  flags=["-std=c99", "-Wall", "-Werror", "-Wno-unused-function"])
    assert mod.lib.twice(21) == 42
