/*
 * pil_hook.c - the PIL emulator's translation-block hook, built for the host (not the target).
 *
 * host/pil/emulator.py compiles this once with the host C compiler into a cffi extension
 * (host.cbuild.build_c, which also takes pil_counter_t's declaration from this file) and
 * installs pil_block_hook as Unicorn's UC_HOOK_BLOCK callback: the same Thumb-2 decoding as
 * emulator.thumb_insn_count (32-bit when the first halfword's top 5 bits are 0b11101/0b11110/
 * 0b11111), on a copy of the flash image, without a Python call per block (about 10x faster
 * than the Python hook).
 */
#include <stdint.h>
typedef struct {
    uint64_t count;      /* instructions in the blocks entered since reset */
    uint64_t limit;      /* stop the emulation when count exceeds it */
    uint64_t outside;    /* blocks outside the image copy (not counted: the call is refused) */
    const uint8_t *image;
    uint64_t base;
    uint64_t len;
    uint64_t ret_addr;   /* the return address: its block is not counted */
    int (*emu_stop)(void *uc);
    /* the cycle estimate (host/pil/cycles.py): per-halfword tables of the image */
    uint64_t cycles;     /* table cycles of the instructions entered since reset */
    uint64_t taken;      /* taken branches since reset (a block entered off the fall-through) */
    const uint8_t *cyc;  /* cycles of the instruction starting at each halfword (NULL: no estimate) */
    const uint8_t *brk;  /* 1 where that instruction is a branch */
    uint64_t prev_end;   /* address after the previous block */
    uint64_t prev_branch; /* the previous block ended with a branch */
} pil_counter_t;

void pil_block_hook(void *uc, uint64_t address, uint32_t size, void *user)
{
    pil_counter_t *c = (pil_counter_t *)user;
    uint64_t off = address - c->base, i = 0, n = 0;
    if (c->prev_branch && address != c->prev_end) {
        c->taken++;
    }
    c->prev_branch = 0;
    if (address == c->ret_addr) {
        return;
    }
    if (address < c->base || off + size > c->len) {
        c->outside++;
        return;
    }
    while (i + 1 < size) {
        uint64_t at = off + i;
        if (c->cyc != 0) {
            uint8_t k = c->cyc[at / 2u];
            c->cycles += k ? k : 1u;
            c->prev_branch = c->brk[at / 2u];
        }
        i += (c->image[off + i + 1] >> 3) >= 0x1Du ? 4u : 2u;
        n++;
    }
    c->prev_end = address + size;
    c->count += n;
    if (c->count > c->limit) {
        c->emu_stop(uc);
    }
}
