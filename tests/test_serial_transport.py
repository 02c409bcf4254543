import asyncio
import os

import pytest

from faithpilot.drivers.errors import DeviceMissing
from faithpilot.drivers.serial_transport import SerialTransport

from ptys import open_pty_pair


def test_bytes_flow_both_ways_over_a_pty():
    pair = open_pty_pair()

    async def main():
        transport = await SerialTransport.open(pair.path, 115200, "test")
        os.write(pair.master, b"\x59\x59hello")
        got = await asyncio.wait_for(transport.read(), 1.0)
        assert transport.write(b"ping")
        await asyncio.sleep(0.05)
        echoed = os.read(pair.master, 100)
        transport.close()
        return got, echoed

    try:
        got, echoed = asyncio.run(main())
    finally:
        pair.close()
    assert got == b"\x59\x59hello"
    assert echoed == b"ping"


def test_bytes_sent_before_the_open_are_discarded():
    # pyserial flushes the input on open, so a receiver's old frames never pass through in one burst at start.
    pair = open_pty_pair()
    os.write(pair.master, b"stale frames from before the start")

    async def main():
        transport = await SerialTransport.open(pair.path, 115200, "test")
        os.write(pair.master, b"fresh")
        got = await asyncio.wait_for(transport.read(), 1.0)
        transport.close()
        return got

    try:
        got = asyncio.run(main())
    finally:
        pair.close()
    assert got == b"fresh"


def test_missing_port_is_a_clear_error():
    async def main():
        await SerialTransport.open("/dev/does-not-exist", 115200, "tfmini")

    with pytest.raises(DeviceMissing, match="tfmini: cannot open serial port '/dev/does-not-exist'"):
        asyncio.run(main())
