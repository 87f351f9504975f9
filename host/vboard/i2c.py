"""I2C1 master (RM0090 section 27) with the bus and the MS5837 model behind it.

The model follows the master event sequence of RM0090 section 27.3.3 (figures 243-244 and the
1-, 2- and N-byte reception procedures): START -> SB (EV5, cleared by reading SR1 then writing
DR with the address) -> address byte -> ADDR, or AF on a NACK (EV6, ADDR cleared by reading SR1
then SR2; TRA tells the direction) -> data: TXE/BTF when transmitting (EV8, EV8_2), RXNE/BTF
when receiving (EV7, EV7_1), with the (N)ACK of each received byte from CR1.ACK -- at the end of
the byte, or for POS = 1 as it was when the byte entered the shift register -> STOP (cleared
by hardware when sent; BUSY and MSL drop). Bytes take 9 SCL periods and START/STOP one, with
the SCL period from CCR (standard mode: Thigh = Tlow = CCR * T_PCLK1; fast mode DUTY 0: Tlow =
2 Thigh; DUTY 1: 16/9), PCLK1 from RCC. CR2.FREQ and TRISE are checked against PCLK1 (27.6.2,
27.6.9). BUSY is set from START to STOP and while a device holds SCL or SDA low.

Bus-level faults, injected through `BusFaults`: NACK of the address; SDA held low by the
sensor (released after a number of SCL clocks, e.g. those of a bus recovery, or never);
SCL stretched forever; the sensor going silent mid-transfer (its bytes read 0xFF, its address
is NACKed). The GPIO model reads the lines through `scl_level`/`sda_level` and reports the
SCL edges that the firmware's recovery makes with the pins as open-drain outputs.
"""
from __future__ import annotations

from dataclasses import dataclass

from .core import PS, Stop
from .periph import Reg


@dataclass
class BusFaults:
    nack_addr: int = 0          # NACK the next n address bytes for the sensor (-1: until cleared)
    sda_low_clocks: int = 0     # the sensor holds SDA low until it sees this many SCL clocks (-1: forever)
    scl_stretch: bool = False   # the sensor holds SCL low (stretches) forever while set
    silent_after: int = -1      # the sensor stops answering after this many more data bytes (-1: never)
    silent: bool = False        # the sensor does not answer (address NACK, bytes 0xFF)


class SensorBridge:
    """Byte-level slave at 0x76 in front of host/ms5837_model.py's transaction-level MS5837Model."""

    def __init__(self, model, faults: BusFaults):
        self.model, self.f = model, faults
        self.addr = 0x76
        self._rx = b""
        self._stall = False

    def _count_byte(self):
        if self.f.silent_after > 0:
            self.f.silent_after -= 1
            if self.f.silent_after == 0:
                self.f.silent = True
                self.f.silent_after = -1

    def address(self, addr7: int, read: bool) -> str:
        """'ack', 'nack' or 'stall' for the address byte."""
        if addr7 != self.addr or self.f.silent:
            return "nack"
        if self.f.nack_addr:
            self.f.nack_addr -= 1 if self.f.nack_addr > 0 else 0
            return "nack"
        if read:
            pend = self.model.pending_command()
            n = 2 if pend is not None and 0xA0 <= pend <= 0xAE else 3   # a PROM word, else the 24-bit ADC
            rc, data = self.model.read(addr7, n)
            if rc == -2:
                return "stall"
            if rc != 0:
                return "nack"
            self._rx = bytes(data)
        return "ack"

    def write_byte(self, b: int) -> str:
        if self.f.silent:
            return "nack"
        self._count_byte()
        rc = self.model.write(self.addr, bytes([b]))
        return "ack" if rc == 0 else ("stall" if rc == -2 else "nack")

    def read_byte(self) -> int:
        if self.f.silent:
            return 0xFF
        self._count_byte()
        if self.f.silent:
            return 0xFF
        if self._rx:
            b, self._rx = self._rx[0], self._rx[1:]
            return b
        return 0xFF


class I2C(Reg):
    """I2C1 at 0x40005400: CR1, CR2, OAR1, OAR2, DR, SR1, SR2, CCR, TRISE, FLTR."""

    name = "I2C1"

    def __init__(self, m, rcc, slave: SensorBridge, enbit=21):
        super().__init__(m, rcc, 0x40, enbit)
        self.slave, self.faults = slave, slave.f
        self.transfers = 0           # STARTs sent
        self.stops = 0               # STOPs sent
        self.bytes = 0
        self.after_nack = 0          # bytes clocked in after the master had NACKed one (each reads 0xFF)
        self._scl_clocks = 0
        self.reset("power-on")

    # ---- state ---------------------------------------------------------------------------------
    def reset(self, cause):
        self.cr1 = self.cr2 = self.oar1 = self.oar2 = self.ccr = self.fltr = 0
        self.trise = 2
        self._clear_state()

    def _clear_state(self):
        self.sr1 = 0
        self.msl = self.busy_xfer = self.tra = False
        self.state = "idle"
        self.dr = None
        self.shift = None            # transmit: byte shifting; receive: byte held (BTF)
        self.shift_ack = True
        self.rx_busy = False
        self.rx_nacked = False
        self.stop_pending = False
        self.sr1_read = False
        self.sb_seen = False
        self.ack_at_start = True
        self.ev = None
        self.polls = 0

    def _cancel(self):
        if self.ev is not None:
            self.ev.cancel()
            self.ev = None

    def _later(self, periods: float, fn):
        self._cancel()
        self.ev = self.m.at(self.m.now_ps() + int(periods * self.scl_period_ps()), fn)

    # ---- timing --------------------------------------------------------------------------------
    def scl_hz(self) -> float:
        """SCL frequency from CCR and PCLK1 (RM0090 27.6.8), rise and fall times ignored."""
        pclk1 = self.rcc.tree()["pclk1_hz"]
        c = self.ccr & 0xFFF
        if c == 0:
            return 0.0
        if self.ccr & 0x8000:
            return pclk1 / ((25 if self.ccr & 0x4000 else 3) * c)
        return pclk1 / (2 * c)

    def scl_period_ps(self) -> int:
        f = self.scl_hz()
        if f <= 0:
            raise Stop("I2C1 enabled with CCR = 0", self.m.pc, self.m.image.symbolize(self.m.pc))
        return int(PS / f)

    def check_config(self):
        pclk1 = self.rcc.tree()["pclk1_hz"]
        freq = self.cr2 & 0x3F
        if freq != pclk1 // 1_000_000:
            self.note(f"I2C_CR2.FREQ = {freq} but PCLK1 = {pclk1} Hz (RM0090 27.6.2)")
        fm = bool(self.ccr & 0x8000)
        want = (freq * 300 // 1000 + 1) if fm else freq + 1
        if self.trise != want:
            self.note(f"I2C_TRISE = {self.trise}, RM0090 27.6.9 gives {want} for {'fast' if fm else 'standard'} mode")

    # ---- lines (GPIO side) -----------------------------------------------------------------------
    def scl_level(self) -> bool:
        return not self.faults.scl_stretch

    def sda_level(self) -> bool:
        return self.faults.sda_low_clocks == 0

    def on_gpio(self, port, pin, level):
        """An SCL edge made by the firmware through GPIO (bus recovery): the sensor shifts out a bit."""
        if pin == 8 and level == 0 and self.faults.sda_low_clocks > 0:
            self.faults.sda_low_clocks -= 1

    def bus_held(self) -> bool:
        return not self.scl_level() or not self.sda_level()

    # ---- the sequence ----------------------------------------------------------------------------
    def _start_done(self):
        self.ev = None
        if self.bus_held():
            self._later(1, self._start_done)             # START waits for a free bus
            return
        self.cr1 &= ~(1 << 8)
        self.sr1 |= 1                                     # SB
        self.rx_nacked = False
        self.msl = self.busy_xfer = True
        self.state = "sb"
        self.transfers += 1

    def _addr_done(self, byte):
        self.ev = None
        r = self.slave.address(byte >> 1, bool(byte & 1))
        if r == "stall" or self.faults.scl_stretch:
            self.state = "stalled"
            return
        if r == "nack":
            self.sr1 |= 1 << 10                            # AF
            self.state = "af"
            return
        self.sr1 |= 1 << 1                                 # ADDR
        self.tra = not (byte & 1)
        self.state = "addr"

    def _addr_cleared(self):
        if self.tra:
            self.state = "tx"
            self.sr1 |= 1 << 7                             # TXE
        else:
            self.state = "rx"
            self._rx_begin()

    def _tx_begin(self, b):
        self.shift = b
        self._later(9, self._tx_done)

    def _tx_done(self):
        self.ev = None
        if self.faults.scl_stretch:
            self.state = "stalled"
            return
        r = self.slave.write_byte(self.shift)
        self.bytes += 1
        self.shift = None
        if r == "stall":
            self.state = "stalled"
            return
        if r == "nack":
            self.sr1 |= 1 << 10
            self.state = "af"
            return
        if self.dr is not None:
            b, self.dr = self.dr, None
            self.sr1 |= 1 << 7
            self._tx_begin(b)
        else:
            self.sr1 |= (1 << 2) | (1 << 7)                # BTF, TXE
            if self.stop_pending:
                self._later(1, self._stop_done)

    def _rx_begin(self):
        self.rx_busy = True
        self.ack_at_start = bool(self.cr1 & (1 << 10))
        self._later(9, self._rx_done)

    def _rx_done(self):
        self.ev = None
        if self.faults.scl_stretch:
            self.state = "stalled"
            return
        ack = self.ack_at_start if self.cr1 & (1 << 11) else bool(self.cr1 & (1 << 10))
        b = 0xFF if self.rx_nacked else self.slave.read_byte()   # after a NACK the slave has let SDA go
        self.bytes += 1
        self.rx_busy = False
        if self.rx_nacked:
            self.after_nack += 1
        if not ack and not self.rx_nacked:
            self.slave._rx = b""                           # the slave's transfer ends with the NACK
        self.rx_nacked = self.rx_nacked or not ack
        if self.dr is None:
            self.dr = b
            self.sr1 |= 1 << 6                             # RXNE
            # RM0090 27.3.3: the master goes on clocking bytes in until STOP (or a repeated START) is
            # set, NACKed or not; a byte after a NACK reads 0xFF (SDA released)
            if not self.stop_pending:
                self._rx_begin()
        else:
            self.shift, self.shift_ack = b, ack
            self.sr1 |= 1 << 2                             # BTF: SCL stretched until DR is read
        if self.stop_pending and not self.rx_busy:
            self._later(1, self._stop_done)

    def _stop_done(self):
        self.ev = None
        self.stops += 1
        self.cr1 &= ~(1 << 9)
        self.msl = self.busy_xfer = self.tra = False
        self.stop_pending = False
        self.rx_nacked = False
        self.state = "idle"
        self.sr1 &= ~((1 << 1) | (1 << 2) | (1 << 7))
        self.slave._rx = b""

    def _request_stop(self):
        if self.state in ("sb", "idle"):
            return
        self.stop_pending = True
        if self.state in ("af",) or (self.state == "tx" and self.shift is None) or \
                (self.state == "rx" and not self.rx_busy):
            self._later(1, self._stop_done)

    # ---- registers -------------------------------------------------------------------------------
    def _status_poll(self):
        """A poll of a status register: after a few in a row, let time pass to the next bus event."""
        if self.m.debug_access:
            return                                            # a debugger's read (VirtualBoard.peek): no poll
        self.polls += 1
        if self.polls < 3:
            return
        primask, basepri = self.m._rd_mask.read()
        if not primask & 1 and not basepri & 0xF0:
            # not inside an IRQ-masked window (PRIMASK, or BASEPRI masking some priority): there the silicon
            # runs the few instructions at core speed, and skipping time would let bus events land inside a
            # window that is short on the chip
            t_next = self.m.next_event_t()
            limit = self.m.now_ps() + 20_000_000              # 20 µs when no bus event is coming
            if self.ev is not None and not self.ev.cancelled:
                limit = min(limit, self.ev.t) if self.ev.t > self.m.now_ps() else limit
            if t_next is not None:
                limit = min(limit, t_next)
            self.m.skip_to(limit)

    def read(self, off, size):
        if not self.clocked():
            return 0
        if off == 0x00:
            self._status_poll()
            return self.cr1
        if off == 0x04:
            return self.cr2
        if off == 0x08:
            return self.oar1
        if off == 0x0C:
            return self.oar2
        if off == 0x10:
            self.polls = 0
            return self._read_dr()
        if off == 0x14:
            self._status_poll()
            self.sr1_read = True
            self.sb_seen = bool(self.sr1 & 1)          # the read that SB's clearing needs (RM0090 27.6.6)
            return self.sr1
        if off == 0x18:
            self._status_poll()
            v = self.msl | ((self.busy_xfer or self.bus_held()) << 1) | (self.tra << 2)
            if self.sr1_read and self.sr1 & (1 << 1):
                self.sr1 &= ~(1 << 1)
                self.sr1_read = False
                self._addr_cleared()
            return v
        if off == 0x1C:
            return self.ccr
        if off == 0x20:
            return self.trise
        if off == 0x24:
            return self.fltr
        self.bad("read", off)

    def _read_dr(self):
        if self.dr is None:
            return 0
        v = self.dr
        self.sr1_read = False
        if self.shift is not None and not self.tra:
            self.dr, self.shift = self.shift, None
            self.sr1 &= ~(1 << 2)
            if not self.stop_pending and self.state == "rx":
                self._rx_begin()                       # on clocking, NACKed or not (see _rx_done)
        else:
            self.dr = None
            self.sr1 &= ~(1 << 6)
        return v

    def write(self, off, size, value):
        if not self.clocked():
            return
        self.polls = 0
        if off == 0x00:
            self._write_cr1(value)
        elif off == 0x04:
            self.cr2 = value & 0x1F3F
        elif off == 0x08:
            self.oar1 = value
        elif off == 0x0C:
            self.oar2 = value
        elif off == 0x10:
            self._write_dr(value & 0xFF)
        elif off == 0x14:
            self.sr1 &= value | 0x00FF                     # rc_w0 error bits; event bits are read-only
        elif off == 0x1C:
            if self.cr1 & 1:
                self.note("I2C_CCR written with PE = 1 (RM0090 27.6.8)")
            self.ccr = value & 0xCFFF
        elif off == 0x20:
            if self.cr1 & 1:
                self.note("I2C_TRISE written with PE = 1 (RM0090 27.6.9)")
            self.trise = value & 0x3F
        elif off == 0x24:
            self.fltr = value & 0x1F
        else:
            self.bad("write", off, value)

    def _write_cr1(self, value):
        old = self.cr1
        if value & (1 << 15):                              # SWRST: every register to its reset value
            self._cancel()
            self.cr1 = 1 << 15
            self.cr2 = self.oar1 = self.oar2 = self.ccr = self.fltr = 0
            self.trise = 2
            self._clear_state()
            return
        if old & (1 << 9) and old & 1 and value & 1:
            # RM0090 27.6.1: no write to I2C_CR1 while STOP (START, PEC) is set, or a second STOP
            self.note("I2C_CR1 written while STOP is pending (RM0090 27.6.1: may set a second STOP)")
        self.cr1 = value & 0xBFFB
        if not value & 1:                                  # PE = 0: the transfer is abandoned
            if old & 1:
                self._cancel()
                self._clear_state()
            self.cr1 &= ~((1 << 8) | (1 << 9) | (1 << 10))
            return
        if not old & 1:
            self.check_config()
        if value & (1 << 8) and not old & (1 << 8) and self.state in ("idle",):
            self._later(1, self._start_done)
        if value & (1 << 9) and not old & (1 << 9):
            self._request_stop()

    def _write_dr(self, b):
        if self.state == "sb" and self.sr1 & 1:
            if not self.sb_seen:
                # RM0090 27.6.6: SB is cleared by reading SR1 and then writing DR; without the read SB stays
                self.note("I2C_DR written with SB set but no SR1 read first (RM0090 27.6.6): no address sent")
                return
            self.sb_seen = False
            self.sr1 &= ~1
            self.state = "address"
            self._later(9, lambda: self._addr_done(b))
            return
        if self.state == "tx":
            self.sr1 &= ~(1 << 2)
            if self.shift is None:
                self._tx_begin(b)
            else:
                self.dr = b
                self.sr1 &= ~(1 << 7)
            return
        self.note(f"I2C_DR written in state {self.state}")
