"""The service's uvicorn protocol sends a response in one piece (CoalescingTransport):
the small writes of one loop iteration in one send, in order; large writes, closes and
what was pending keep their order."""

from __future__ import annotations

import asyncio

from app.service.protocol import CoalescingTransport


class FakeTransport:
    def __init__(self) -> None:
        self.sent: list[bytes] = []
        self.closed = False

    def write(self, data: bytes) -> None:
        assert not self.closed
        self.sent.append(bytes(data))

    def is_closing(self) -> bool:
        return self.closed

    def close(self) -> None:
        self.closed = True

    def get_write_buffer_size(self) -> int:
        return 0

    def get_extra_info(self, name: str) -> str:
        return f"extra:{name}"


def test_writes_of_one_iteration_leave_together_in_order():
    async def main() -> FakeTransport:
        fake = FakeTransport()
        t = CoalescingTransport(fake, asyncio.get_running_loop())  # type: ignore[arg-type]
        t.write(b"HTTP/1.1 200 OK\r\n\r\n")
        t.write(b"body")
        assert fake.sent == [] and t.get_write_buffer_size() == 23
        await asyncio.sleep(0)
        assert fake.sent == [b"HTTP/1.1 200 OK\r\n\r\nbody"]
        t.write(b"next")
        big = b"x" * CoalescingTransport.DIRECT
        t.write(big)  # what was pending first, then the large write as it is
        assert fake.sent[1:] == [b"next", big]
        t.write(b"last")
        t.close()  # flushed before the close
        assert fake.sent[-1] == b"last" and fake.closed
        await asyncio.sleep(0)
        assert t.get_extra_info("peername") == "extra:peername"  # the rest is the transport's
        return fake

    fake = asyncio.run(main())
    assert len(fake.sent) == 4
