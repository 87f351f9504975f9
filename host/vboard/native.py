"""Native helpers of the core: the per-block instruction counter (C, built once) and batched register access."""
from __future__ import annotations

import ctypes
import functools
import os
import shutil

from .elf import VBoardError

HOOK_C = r"""
#include <stdint.h>
typedef struct {
    uint64_t count;            /* instructions in the blocks entered */
    uint64_t limit;            /* stop when count reaches it */
    const uint8_t *image;      /* copy of the flash image, for the Thumb instruction lengths */
    uint64_t base;
    uint64_t len;
    int (*emu_stop)(void *uc);
} vb_counter_t;

void vb_block_hook(void *uc, uint64_t address, uint32_t size, void *user)
{
    vb_counter_t *c = (vb_counter_t *)user;
    uint64_t off = address - c->base, i = 0, n = 0;
    if (address >= c->base && off + size <= c->len) {
        while (i + 1 < size) {
            i += (c->image[off + i + 1] >> 3) >= 0x1Du ? 4u : 2u;
            n++;
        }
    } else {
        n = size / 2u;
    }
    c->count += n;
    if (c->count >= c->limit) {
        c->emu_stop(uc);
    }
}
"""


class Counter(ctypes.Structure):
    _fields_ = [("count", ctypes.c_uint64), ("limit", ctypes.c_uint64), ("image", ctypes.c_void_p),
                ("base", ctypes.c_uint64), ("len", ctypes.c_uint64), ("emu_stop", ctypes.c_void_p)]


class _Hook:
    """The built counter: vb_block_hook as the address Unicorn calls (the extension stays loaded)."""

    def __init__(self, mod):
        self.mod = mod
        addr = mod.ffi.cast("uintptr_t", mod.ffi.addressof(mod.lib, "vb_block_hook"))
        self.vb_block_hook = ctypes.c_void_p(int(addr))


@functools.cache
def hook_lib() -> _Hook:
    """The instruction counter, built once with the host compiler (host.cbuild.build_c); its
    vb_counter_t must be the layout of Counter (checked here against the C declaration)."""
    from host.cbuild import build_c

    if shutil.which(os.environ.get("CC", "gcc")) is None:
        raise VBoardError("the virtual board needs a host C compiler (gcc) for its instruction counter")
    try:
        mod = build_c("vboard_hook", HOOK_C, flags=["-O2", "-std=c99", "-Wall", "-Werror"])
    except Exception as exc:  # noqa: BLE001 - a compiler error, no Python headers
        raise VBoardError(f"building the instruction counter failed: {str(exc).strip()[:200]}") from None
    ffi = mod.ffi
    if ffi.sizeof("vb_counter_t") != ctypes.sizeof(Counter) or any(
            ffi.offsetof("vb_counter_t", name) != getattr(Counter, name).offset for name, _ in Counter._fields_):
        raise VBoardError("native.Counter does not match vb_counter_t in HOOK_C")
    return _Hook(mod)


class RegBatch:
    """Read or write a fixed list of registers in one uc_reg_*_batch call (the per-register Python path is slow)."""

    def __init__(self, uclib, uch, ids):
        self.lib, self.uch, self.n = uclib, uch, len(ids)
        self.ids = (ctypes.c_int32 * self.n)(*ids)
        self.vals = (ctypes.c_uint64 * self.n)()
        base = ctypes.addressof(self.vals)
        self.ptrs = (ctypes.c_void_p * self.n)(*[base + 8 * i for i in range(self.n)])

    def read(self) -> list:
        for i in range(self.n):
            self.vals[i] = 0
        self.lib.uc_reg_read_batch(self.uch, self.ids, self.ptrs, self.n)
        return [v & 0xFFFFFFFF for v in self.vals]

    def write(self, values) -> None:
        for i, v in enumerate(values):
            self.vals[i] = v & 0xFFFFFFFF
        self.lib.uc_reg_write_batch(self.uch, self.ids, self.ptrs, self.n)


