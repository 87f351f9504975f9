"""Issue 24, the remaining board items on the virtual board: the brown-out level (item 8) and the crystal
frequency checked against HSI before the PLL starts (item 9). Each model change is shown on its own, then
the image's behaviour that it makes visible.
"""
from host.vboard.clock import FlashIface

PS_PER_MS = 10**9
OPTCR_FACTORY = 0x0FFFAAED     # RM0090 3.9.10: FLASH_OPTCR reset value (BOR_LEV = 11: off; OPTLOCK set)
BOR_LEV_MASK = 0xC             # FLASH_OPTCR bits 3:2; 00 = BOR level 3 (2.70-3.60 V)


def _boot(b, limit_ms=3000):
    """Run until the superloop's first app_step (or limit_ms of emulated time)."""
    t = b.t_us
    while b.t_main is None and b.t_us < t + limit_ms * 1000:
        b.run_us(b.t_us + 50_000)
    assert b.t_main is not None, "no superloop"


# ---- item 8: brown-out reset level ---------------------------------------------------------------------

def test_flash_model_option_bytes_factory_value_and_lock(elf):
    """The model change: FLASH_OPTCR reads the factory value (BOR_LEV = 11, OPTLOCK set) before the image
    runs; a write while OPTLOCK is set is ignored and noted; the option bytes survive a reset."""
    from host.vboard.board import VirtualBoard

    b = VirtualBoard(elf)
    fl = b.flash
    assert fl.read(0x14, 4) == OPTCR_FACTORY and (fl.read(0x14, 4) >> 2) & 3 == 0b11
    fl.write(0x14, 4, OPTCR_FACTORY & ~BOR_LEV_MASK & ~1 | 2)
    assert fl.read(0x14, 4) == OPTCR_FACTORY and fl.opt_writes == []
    assert any("OPTLOCK" in n for n in fl.notes)
    fl.write(0x08, 4, FlashIface.OPTKEY1)
    fl.write(0x08, 4, FlashIface.OPTKEY2)
    assert fl.read(0x14, 4) & 1 == 0                            # unlocked
    fl.reset("pin")
    assert fl.read(0x14, 4) == OPTCR_FACTORY                    # locked again, nothing programmed
    b2 = VirtualBoard(elf, bor_lev=0)
    assert b2.flash.read(0x14, 4) == OPTCR_FACTORY & ~BOR_LEV_MASK


def test_first_boot_sets_bor_level_3_once(elf):
    """Factory option bytes (BOR_LEV = 11): the first boot programs BOR level 3 with one option-byte write
    that keeps every other bit (RDP 0xAA, nWRP, WDG_SW, nRST_*); the next boot (a software reset, the
    option bytes reloaded) finds it set and writes nothing; the OPTCR is locked again after the write.
    The old image never wrote the option bytes (BOR stayed off)."""
    from host.vboard.board import VirtualBoard

    b = VirtualBoard(elf)
    _boot(b)
    fl = b.flash
    assert len(fl.opt_writes) == 1, fl.opt_writes
    written = fl.opt_writes[0][1]
    assert written & BOR_LEV_MASK == 0                           # level 3
    assert written == OPTCR_FACTORY & ~BOR_LEV_MASK & ~0x3       # nothing else changed (OPTLOCK, OPTSTRT aside)
    assert fl.read(0x14, 4) & 1                                  # OPTLOCK set again
    assert b.board_diag()["init_errors"] == 0 and b.board_diag()["clock_status"] == 0
    assert not [n for n in fl.notes if "OPTCR" in n]
    b.m.request_reset("software")
    b.run_us(b.t_us + 10)
    _boot(b)
    assert len(b.m.reset_log) == 1 and len(fl.opt_writes) == 1
    assert fl.read(0x14, 4) == (OPTCR_FACTORY & ~BOR_LEV_MASK)


def test_bor_already_set_is_not_rewritten(elf):
    """Option bytes with BOR level 3 already (a board set at the bench): no option-byte write at all."""
    from host.vboard.board import VirtualBoard

    b = VirtualBoard(elf, bor_lev=0)
    _boot(b)
    assert b.flash.opt_writes == [] and b.board_diag()["init_errors"] == 0
