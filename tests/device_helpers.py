"""Helpers of the device driver tests: polling with a deadline, a UDP port of one's own."""

import socket
import time


def wait_for(pred, timeout_s: float = 3.0) -> bool:
    """Poll ``pred`` every 5 ms until it is true (True) or ``timeout_s`` passed (False)."""
    t_end = time.perf_counter() + timeout_s
    while time.perf_counter() < t_end:
        if pred():
            return True
        time.sleep(0.005)
    return False


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("", 0))
        return s.getsockname()[1]


def free_endpoint() -> str:
    """A Zenoh TCP endpoint on a free loopback port."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def first_error(call, timeout_s: float = 3.0) -> tuple[Exception | None, float]:
    """Call ``call()`` every 5 ms until it raises: (the exception, seconds it took), or
    (None, timeout_s) when it never did."""
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < timeout_s:
        try:
            call()
        except Exception as exc:  # noqa: BLE001 (the test checks which)
            return exc, time.perf_counter() - t0
        time.sleep(0.005)
    return None, timeout_s


def succeeds(call) -> bool:
    """``call()`` returned without raising."""
    try:
        call()
        return True
    except Exception:  # noqa: BLE001
        return False


def run_node_acked(argv: list[str], name: str, timeout_s: float = 90.0):
    """Run ``exograsp node NAME ...`` (``argv`` after ``node``) as a process and acknowledge
    its READY as a session does (a node's loop starts on the session's CONTROL); returns
    the finished ``subprocess.CompletedProcess``-like (returncode, stdout, stderr)."""
    import os
    import subprocess
    import sys

    from teleop.bus import BusConfig, ZenohBus
    from teleop.bus.handshake import ReadyBoard

    endpoint = free_endpoint()
    proc = subprocess.Popen([sys.executable, "-m", "exograsp", "node", *argv, "--listen", endpoint],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env={**os.environ})
    try:
        with ZenohBus(BusConfig(connect=(endpoint,))) as bus:
            board = ReadyBoard(bus)
            if board.wait_for(lambda ready: name in ready, timeout_s):
                board.ack([name])
            out, err = proc.communicate(timeout=timeout_s)
            board.close()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)
