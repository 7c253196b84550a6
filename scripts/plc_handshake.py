#!/usr/bin/python3
"""Drives stationd through the Modbus handshake as a PLC would (docs/register-map.md).

Each cycle: write the part id and trigger enable, wait for trigger ready, raise trigger, wait for
result valid, read the status and result block 100-117 in one request, acknowledge the result and
drop the trigger. Prints a table, or one JSON object per cycle with --json.

It needs Debian's python3-pymodbus and runs under /usr/bin/python3 (the interpreter Debian's
packages are installed for).
"""
import argparse
import json
import math
import struct
import sys
import time

try:
    from pymodbus.client import ModbusTcpClient
except ImportError:  # pragma: no cover - the message is the point
    sys.exit("plc_handshake: pymodbus is missing: apt-get install python3-pymodbus, and run this "
             "with /usr/bin/python3")

ENABLE, TRIGGER, RESULT_ACK, CLEAR_FAULT = 1, 2, 4, 8
ONLINE, TRIGGER_READY, TRIGGER_ACK, BUSY, RESULT_VALID, RESULT_PASS, FAULT, CALIBRATED = (
    1 << i for i in range(8))
DECISIONS = {0: "none", 1: "pass", 2: "fail-low", 3: "fail-high", 4: "invalid"}
INVALID = -0x80000000


def s32(hi, lo):
    v = (hi << 16) | lo
    return v - (1 << 32) if v & 0x80000000 else v


def none_if_nan(x):
    return None if math.isnan(x) else x


def u32(hi, lo):
    return (hi << 16) | lo


class Plc:
    def __init__(self, host, port, unit, word_order):
        self.client = ModbusTcpClient(host, port=port, timeout=5)
        if not self.client.connect():
            sys.exit(f"plc_handshake: cannot connect to {host}:{port}: is stationd running with "
                     f"plc.tcp_port = {port}?")
        self.unit = unit
        self.word_order = word_order

    def read_block(self):
        r = self.client.read_holding_registers(100, 18, slave=self.unit)
        if r.isError():
            raise RuntimeError(f"reading holding registers 100-117: {r}")
        return list(r.registers)

    def write_control(self, word, part_id=None):
        values = [word] if part_id is None else [word, part_id >> 16, part_id & 0xFFFF]
        r = self.client.write_registers(0, values, slave=self.unit)
        if r.isError():
            raise RuntimeError(f"writing the control block: {r}")

    def wait(self, predicate, what, timeout_s):
        deadline = time.monotonic() + timeout_s
        while True:
            block = self.read_block()
            if predicate(block[0]):
                return block
            if block[0] & FAULT:
                raise RuntimeError(f"station in fault (code {block[2]}) while waiting for {what}")
            if time.monotonic() > deadline:
                raise RuntimeError(f"no {what} within {timeout_s} s (status word 0x{block[0]:04x})")
            time.sleep(0.002)

    def decode(self, block):
        if self.word_order == "ABCD":
            raw = struct.pack(">HH", block[12], block[13])
        else:
            raw = struct.pack(">HH", block[13], block[12])
        diameter_um = s32(block[7], block[8])
        uncertainty_um = s32(block[9], block[10])
        major_um = s32(block[16], block[17])
        return {
            "status_word": block[0],
            "heartbeat": block[1],
            "fault_code": block[2],
            "measurement_id": u32(block[3], block[4]),
            "part_id": u32(block[5], block[6]),
            "diameter_um": None if diameter_um == INVALID else diameter_um,
            "uncertainty_um": None if uncertainty_um == INVALID else uncertainty_um,
            "decision": DECISIONS.get(block[11], str(block[11])),
            # An invalid result's float is NaN, which JSON cannot hold: it is given as null.
            "diameter_mm_float": none_if_nan(struct.unpack(">f", raw)[0]),
            "points": block[14],
            "cycle_time_ms": block[15] / 10.0,
            "major_axis_um": None if major_um == INVALID else major_um,
            "result_pass": bool(block[0] & RESULT_PASS),
        }

    def cycle(self, part_id, timeout_s):
        self.write_control(ENABLE, part_id)
        before = self.wait(lambda s: s & TRIGGER_READY, "trigger ready", timeout_s)
        previous_id = u32(before[3], before[4])
        t0 = time.monotonic()
        self.write_control(ENABLE | TRIGGER)
        block = self.wait(
            lambda s: (s & RESULT_VALID) and not (s & BUSY), "result valid", timeout_s)
        latency_ms = (time.monotonic() - t0) * 1000.0
        row = self.decode(block)
        row["latency_ms"] = latency_ms
        row["previous_id"] = previous_id
        # Trigger back to 0 and the result acknowledged in one write, then the ack bit dropped.
        self.write_control(ENABLE | RESULT_ACK)
        self.wait(lambda s: not (s & RESULT_VALID) and not (s & TRIGGER_ACK), "result ack",
                  timeout_s)
        self.write_control(ENABLE)
        return row


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=1502)
    p.add_argument("--unit", type=int, default=1)
    p.add_argument("--word-order", choices=["ABCD", "CDAB"], default="ABCD")
    p.add_argument("--cycles", type=int, default=10)
    p.add_argument("--first-part", type=int, default=1001)
    p.add_argument("--timeout", type=float, default=60.0, help="per step, seconds")
    p.add_argument("--json", action="store_true", help="one JSON object per cycle")
    a = p.parse_args()

    plc = Plc(a.host, a.port, a.unit, a.word_order)
    start = plc.read_block()
    t_start = time.monotonic()
    if not a.json:
        print(f"{'part':>6} {'id':>6} {'diameter mm':>12} {'u mm':>8} {'decision':>9} "
              f"{'points':>6} {'cycle ms':>9} {'latency ms':>10}")
    for i in range(a.cycles):
        try:
            row = plc.cycle(a.first_part + i, a.timeout)
        except RuntimeError as e:
            print(f"plc_handshake: cycle {i + 1}: {e}", file=sys.stderr)
            return 1
        if a.json:
            print(json.dumps(row), flush=True)
        else:
            d = "-" if row["diameter_um"] is None else f"{row['diameter_um'] / 1000.0:.3f}"
            u = "-" if row["uncertainty_um"] is None else f"{row['uncertainty_um'] / 1000.0:.3f}"
            print(f"{row['part_id']:>6} {row['measurement_id']:>6} {d:>12} {u:>8} "
                  f"{row['decision']:>9} {row['points']:>6} {row['cycle_time_ms']:>9.1f} "
                  f"{row['latency_ms']:>10.1f}", flush=True)
    end = plc.read_block()
    elapsed = time.monotonic() - t_start
    beats = (end[1] - start[1]) % 65536
    summary = {"summary": True, "cycles": a.cycles, "seconds": elapsed, "heartbeats": beats}
    if a.json:
        print(json.dumps(summary))
    else:
        print(f"heartbeat counted {beats} in {elapsed:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
