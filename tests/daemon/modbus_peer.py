#!/usr/bin/python3
"""A PLC played by pymodbus: the trigger / result handshake of docs/register-map.md over Modbus TCP.

Run by tests/daemon/test_modbus_server.cpp under Debian's /usr/bin/python3 (python3-pymodbus 3.0).
It prints one JSON object with the status word seen at each step and the decoded result; the
test asserts the figures. Exit status 0 when every step completed, 1 (with the reason on stderr)
when one did not.
"""

import argparse
import json
import struct
import sys
import time

from pymodbus.client import ModbusTcpClient

ENABLE, TRIGGER, RESULT_ACK = 1 << 0, 1 << 1, 1 << 2
ONLINE, READY, ACK, BUSY, VALID = 1 << 0, 1 << 1, 1 << 2, 1 << 3, 1 << 4


def fail(message):
    print(message, file=sys.stderr)
    sys.exit(1)


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--port", type=int, required=True)
    parser.add_argument("--unit", type=int, default=1)
    parser.add_argument("--part-id", type=int, required=True)
    parser.add_argument("--timeout", type=float, default=10.0)
    args = parser.parse_args()

    client = ModbusTcpClient("127.0.0.1", port=args.port, timeout=3)
    if not client.connect():
        fail(f"cannot connect to 127.0.0.1:{args.port}")

    def read(address, count, input_registers=False):
        call = client.read_input_registers if input_registers else client.read_holding_registers
        rr = call(address, count, slave=args.unit)
        if rr.isError():
            fail(f"read of {address}..{address + count - 1} failed: {rr}")
        return rr.registers

    def write(address, values):
        rr = client.write_registers(address, values, slave=args.unit)
        if rr.isError():
            fail(f"write of {address} failed: {rr}")

    def status():
        return read(100, 1)[0]

    def wait_for(what, predicate):
        deadline = time.monotonic() + args.timeout
        while time.monotonic() < deadline:
            word = status()
            if predicate(word):
                return word
            time.sleep(0.01)
        fail(f"timed out waiting for {what} (status word 0x{status():04X})")

    steps = {}
    steps["start"] = status()
    write(0, [ENABLE])
    steps["enabled"] = wait_for("trigger ready", lambda w: w & READY)
    write(0, [ENABLE | TRIGGER, args.part_id >> 16, args.part_id & 0xFFFF])
    steps["acknowledged"] = wait_for("trigger ack", lambda w: w & ACK)
    steps["result"] = wait_for("result valid", lambda w: (w & VALID) and not (w & BUSY))

    holding = read(100, 18)
    inputs = read(100, 18, input_registers=True)

    write(0, [ENABLE])
    steps["trigger_dropped"] = wait_for("trigger ack off", lambda w: not (w & ACK))
    write(0, [ENABLE | RESULT_ACK])
    steps["result_acked"] = wait_for("result valid off", lambda w: not (w & VALID))
    write(0, [ENABLE])

    # Status registers are read-only: exception 2 (illegal data address).
    rr = client.write_register(100, 0, slave=args.unit)
    write_exception = getattr(rr, "exception_code", None) if rr.isError() else None
    client.close()

    def u32(i):
        return (holding[i] << 16) | holding[i + 1]

    def i32(i):
        return struct.unpack(">i", struct.pack(">I", u32(i)))[0]

    print(json.dumps({
        "status": steps,
        "fc3_equals_fc4": holding == inputs,
        "measurement_id": u32(3),
        "part_id": u32(5),
        "diameter_um": i32(7),
        "uncertainty_um": i32(9),
        "decision": holding[11],
        "diameter_mm": struct.unpack(">f", struct.pack(">HH", holding[12], holding[13]))[0],
        "points": holding[14],
        "cycle_time_tenth_ms": holding[15],
        "major_axis_um": i32(16),
        "write_to_status_exception": write_exception,
    }))


if __name__ == "__main__":
    main()
