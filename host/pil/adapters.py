"""The generated controller and the MS5837 driver math on the emulated Cortex-M4, behind the
interfaces of their host builds (host.cbuild.CController; the cffi build of ms5837.c)."""
from __future__ import annotations

import struct

from codegen.profile import Profile
from codegen.variants import variant_for

from .build import PilImage, build_image
from .emulator import PilMachine
from .errors import PilError


class ArmState:
    """Handle of a controller state: the raw bytes of abc_state_t (mutated in place by step)."""

    __slots__ = ("raw",)

    def __init__(self, raw: bytes):
        self.raw = raw


def _s32(x: int) -> int:
    return x - (1 << 32) if x & 0x80000000 else x


class ArmController:
    """The generated C controller on the emulated Cortex-M4, behind host.cbuild.CController's interface.

    init() -> state, step(state, z_um, zd_um) -> state (the same object, updated),
    to_fstate(state) -> FState, batch(state, z_um, zd_um) -> PWM list.  Also: d (the design),
    last_instructions, step_instructions (one count per step since reset_counts()),
    stack_bytes (high-water since the last paint), image (the PilImage), m (the PilMachine)."""

    name = "ABC_arm"

    def __init__(self, profile: Profile, fd=None, image: PilImage | None = None):
        self.image = image or build_image(profile, fd)
        self.d = self.image.design
        self.m = PilMachine(self.image.elf)
        self.api = self.m.api
        self.variant = variant_for(profile)
        self.profile = profile
        self._fields = self.variant.state_fields(profile, self.d)
        self._state_type = type(self.variant.twin(profile, self.d).init())
        self._check_layout()
        self.step_instructions: list[int] = []
        self.step_cycles: list[tuple[int, int]] = []   # (estimate, with flash wait states) per step
        self.last_instructions = 0

    def _check_layout(self) -> None:
        fmt, off, plan = "<", 0, []
        code = {"int32_t": "i", "uint32_t": "I", "float": "f"}
        for f in self._fields:
            if f.ctype not in code:
                raise PilError(f"state field {f.name}: type {f.ctype} not handled")
            n = f.length or 1
            fmt += code[f.ctype] * n
            plan.append((f.name, off // 4, f.length))
            off += 4 * n
        self.state_size = off
        addr, size = self.m.elf.symbols["pil_state"]
        lay = self.m.words(self.m.sym("pil_layout"), len(self._fields) + 1)
        if size != off or lay[0] != off:
            raise PilError(f"abc_state_t: host layout {off} bytes, ELF pil_state {size}, sizeof {lay[0]}")
        for (name, w, _n), o in zip(plan, lay[1:]):
            if 4 * w != o:
                raise PilError(f"abc_state_t.{name}: host offset {4 * w}, ARM offsetof {o}")
        self._struct = struct.Struct(fmt)
        self._plan = plan
        self.state_addr = addr

    def _load(self, st: ArmState) -> None:
        # always written: the target holds one pil_state, the host any number of handles
        self.m.write(self.state_addr, st.raw)

    def _store(self, st: ArmState) -> None:
        st.raw = self.m.read(self.state_addr, self.state_size)

    def init(self) -> ArmState:
        self.m.call(self.api["init"], self.state_addr)
        st = ArmState(b"")
        self._store(st)
        return st

    def step(self, st: ArmState, z_um: int, zd_um: int) -> ArmState:
        if not (-2**31 <= z_um < 2**31 and -2**31 <= zd_um < 2**31):
            raise OverflowError(f"inputs ({z_um}, {zd_um}) outside int32_t")
        self._load(st)
        self.m.call(self.api["step"], self.state_addr, z_um, zd_um)
        self._store(st)
        self.last_instructions = self.m.last_instructions
        self.step_instructions.append(self.last_instructions)
        if self.m.last_cycles is not None:
            self.step_cycles.append((self.m.last_cycles, self.m.last_cycles_flash))
        return st

    @property
    def tunables(self) -> tuple:
        return self.profile.tunable

    def tunable_set(self, st: ArmState, idx: int, value: float):
        """abc_tunable_set on the target (the float as its float32 bits): (accepted, st), st updated."""
        from codegen.fixedpoint import f32_bits_of

        if not 0 <= idx < 2**32:
            return False, st
        self._load(st)
        r = _s32(self.m.call(self.api["tunable_set_bits"], idx, f32_bits_of(value)))
        self._store(st)
        return r == 0, st

    def tunable_get(self, st: ArmState, idx: int) -> float:
        from codegen.fixedpoint import f32_value

        self._load(st)
        return f32_value(self.m.call(self.api["tunable_get_bits"], idx))

    def to_fstate(self, st: ArmState):
        """The target's state as the twin's state type (FState, F32State, ...: float32 bits are exact)."""
        w = self._struct.unpack(st.raw)
        vals = {name: (tuple(w[i:i + n]) if n else w[i]) for name, i, n in self._plan}
        return self._state_type.from_values(vals)

    def batch(self, st: ArmState, z_um, zd_um) -> list:
        """abc_step_batch on the target, in chunks of the image's buffer size."""
        z_um, zd_um = list(z_um), list(zd_um)
        out, bmax = [], self.api["batch_max"]
        self._load(st)
        for i in range(0, len(z_um), bmax):
            zc, dc = z_um[i:i + bmax], zd_um[i:i + bmax]
            n = len(zc)
            self.m.write(self.api["depth_in"], struct.pack(f"<{n}i", *zc))
            self.m.write(self.api["setpoint_in"], struct.pack(f"<{n}i", *dc))
            self.m.call(self.api["step_batch"], self.state_addr, self.api["depth_in"], self.api["setpoint_in"],
                        self.api["pwm_out"], n)
            out += struct.unpack(f"<{n}i", self.m.read(self.api["pwm_out"], 4 * n))
        self._store(st)
        return out

    @property
    def stack_bytes(self) -> int:
        return self.m.stack_bytes

    def reset_counts(self) -> None:
        """Forget the per-step counts and repaint the stack."""
        self.step_instructions = []
        self.step_cycles = []
        self.m.paint_stack()


# ------------------------------------------------------------------------------------------
# MS5837 driver math on ARM
# ------------------------------------------------------------------------------------------
MS5837_RESULT_FIELDS = (("temp_centi_c", "i"), ("pressure_pa", "i"), ("p_raw", "i"), ("dt", "i"), ("temp1", "i"),
                        ("off1", "q"), ("sens1", "q"), ("p1_raw", "i"), ("ti", "i"), ("offi", "q"), ("sensi", "q"),
                        ("d1", "I"), ("d2", "I"))


class ArmMS5837:
    """ms5837_compensate / _first_order / crc4 / depth_um of firmware_stm32/app/ms5837.c on the Cortex-M4."""

    def __init__(self, machine: PilMachine | None = None, profile: Profile | None = None):
        if machine is None:
            from codegen.profile import load_profile

            machine = PilMachine(build_image(profile or load_profile()).elf)
        self.m = machine
        self.api = machine.api
        lay = machine.words(machine.sym("pil_ms_layout"), 1 + len(MS5837_RESULT_FIELDS))
        self.result_size, self._offsets = lay[0], lay[1:]
        size = machine.elf.symbols["pil_ms_result"][1]
        if size != self.result_size:
            raise PilError(f"ms5837_result_t: sizeof {self.result_size}, pil_ms_result {size}")
        for (name, code), off in zip(MS5837_RESULT_FIELDS, self._offsets):
            if off % struct.calcsize(code):
                raise PilError(f"ms5837_result_t.{name} at {off}: misaligned for {code}")
        self.last_instructions = 0

    def _prom(self, prom) -> None:
        prom = list(prom) + [0] * (8 - len(prom))
        self.m.write(self.api["prom"], struct.pack("<8H", *[p & 0xFFFF for p in prom[:8]]))

    def _result(self) -> dict:
        raw = self.m.read(self.api["ms_result"], self.result_size)
        return {name: struct.unpack_from("<" + code, raw, off)[0]
                for (name, code), off in zip(MS5837_RESULT_FIELDS, self._offsets)}

    def compensate(self, variant: int, prom, d1: int, d2: int, first_order: bool = False) -> dict:
        """The ms5837_result_t fields as a dict (second order unless first_order)."""
        self._prom(prom)
        self.m.write(self.api["ms_result"], b"\xa5" * self.result_size)   # every field must be written
        fn = self.api["ms_compensate_first_order" if first_order else "ms_compensate"]
        self.m.call(fn, variant, self.api["prom"], d1, d2, self.api["ms_result"])
        self.last_instructions = self.m.last_instructions
        return self._result()

    def compensate_first_order(self, variant: int, prom, d1: int, d2: int) -> dict:
        return self.compensate(variant, prom, d1, d2, first_order=True)

    def crc4(self, prom) -> int:
        self._prom(prom)
        r = self.m.call(self.api["ms_crc4"], self.api["prom"]) & 0xFF
        self.last_instructions = self.m.last_instructions
        return r

    def depth_um(self, pressure_pa: int, surface_pa: int, rho_kg_m3: int) -> int:
        r = _s32(self.m.call(self.api["ms_depth_um"], pressure_pa, surface_pa, rho_kg_m3 & 0xFFFF))
        self.last_instructions = self.m.last_instructions
        return r


_MS_SHARED: ArmMS5837 | None = None


def ms5837_arm(kind: str, *args):
    """Run one MS5837 function on the ARM build (a shared image of the default profile).

    kind: "compensate" (variant, prom, d1, d2) -> dict, "first_order" (same) -> dict,
    "crc4" (prom) -> int, "depth_um" (pressure_pa, surface_pa, rho) -> int."""
    global _MS_SHARED
    if _MS_SHARED is None:
        _MS_SHARED = ArmMS5837()
    fn = {"compensate": _MS_SHARED.compensate, "first_order": _MS_SHARED.compensate_first_order,
          "crc4": _MS_SHARED.crc4, "depth_um": _MS_SHARED.depth_um}[kind]
    return fn(*args)
