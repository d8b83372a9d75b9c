"""`idhil check --probe` asks each rig who it is and holds the answer against the config:
a peer that merely answers a line is no cycler, a test bed with another version string is
not the one configured. Each problem is one FAIL line naming the key, and exit 2."""

from __future__ import annotations

import asyncio
import socketserver
import threading
from collections.abc import Iterator

import pytest

from idhil.runtime import cli
from idhil.sim.standins.serve import Standin, serve


class _Toaster(socketserver.StreamRequestHandler):
    def handle(self) -> None:
        for _ in self.rfile:
            self.wfile.write(b"I am a toaster\n")


@pytest.fixture
def toaster() -> Iterator[int]:
    """A real TCP server on loopback that answers every line with the same line."""
    with socketserver.ThreadingTCPServer(("127.0.0.1", 0), _Toaster) as srv:
        srv.daemon_threads = True
        threading.Thread(target=srv.serve_forever, daemon=True).start()
        yield srv.server_address[1]
        srv.shutdown()


@pytest.fixture
def standins() -> Iterator[dict[str, str]]:
    """Both stand-ins on loopback, in a thread of their own (check runs its own loop)."""
    addresses: dict[str, str] = {}
    ready = threading.Event()
    box: list[tuple[asyncio.AbstractEventLoop, asyncio.Event]] = []

    def note(s: Standin) -> None:
        for lst in s.listeners:
            addresses[f"{s.kind} {lst.kind}"] = lst.address
        if len(addresses) == 3:
            ready.set()

    async def main() -> None:
        done = asyncio.Event()
        box.append((asyncio.get_running_loop(), done))
        tasks = [asyncio.create_task(serve("dyno", ["tcp://127.0.0.1:0",
                                                    "can+socketcand://127.0.0.1:0"], ready=note)),
                 asyncio.create_task(serve("cycler", ["tcp://127.0.0.1:0"], ready=note))]
        await done.wait()
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)

    thread = threading.Thread(target=lambda: asyncio.run(main()), daemon=True)
    thread.start()
    assert ready.wait(10.0)
    yield addresses
    loop, done = box[0]
    loop.call_soon_threadsafe(done.set)
    thread.join(5.0)


def check(tmp_path, capsys, toml: str) -> tuple[int, str, str]:
    path = tmp_path / "site.toml"
    path.write_text(toml)
    code = cli.main(["check", str(path), "--probe"])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_a_toaster_does_not_pass_for_a_cycler(tmp_path, capsys, toaster):
    code, out, err = check(tmp_path, capsys,
                           f'[sites.battery]\ncycler = "tcp://127.0.0.1:{toaster}"\n')
    assert code == 2
    fail = [line for line in out.splitlines() if line.startswith("FAIL")]
    assert fail == [fail[0]] and fail[0].startswith("FAIL  sites.battery.cycler_idn: ")
    assert "'I am a toaster'" in fail[0]
    assert err.count("\n") == 1 and "sites.battery.cycler_idn" in err


def test_the_stand_ins_pass_with_the_default_identities_also_by_visa_resource(
        tmp_path, capsys, standins):
    host_port = standins["cycler stream"].removeprefix("tcp://")
    host, port = host_port.rsplit(":", 1)
    code, out, _ = check(tmp_path, capsys,
                         f'[sites.engine]\ndyno_ak = "{standins["dyno stream"]}"\n'
                         f'dyno_can = "{standins["dyno can"]}"\n'
                         f'[sites.battery]\ncycler = "TCPIP::{host}::{port}::SOCKET"\n')
    assert code == 0, out
    assert "ok  sites.engine: dyno answers: idhil-dyno-standin-1.0" in out
    assert "ok  sites.battery.cycler: cycler answers: idhil,cycler stand-in," in out


def test_a_test_bed_of_another_version_fails_naming_the_key(tmp_path, capsys, standins):
    code, out, err = check(tmp_path, capsys,
                           f'[sites.engine]\ndyno_ak = "{standins["dyno stream"]}"\n'
                           f'dyno_can = "{standins["dyno can"]}"\n'
                           'dyno_version = "AVL PUMA"\n')
    assert code == 2
    assert "FAIL  sites.engine.dyno_version: the test bed at " in out
    assert "'idhil-dyno-standin-1.0', which does not match 'AVL PUMA'" in out
    assert err.count("\n") == 1


@pytest.mark.parametrize(("toml", "problem"), [
    ('[sites.battery]\ncycler = "TCPIP::10.0.0.5::INSTR"\n', "VXI-11"),
    ('[sites.battery]\ncycler = "ASRL3::INSTR"\n', "no portable device path"),
    ('[sites.battery]\ncycler_idn = "(unclosed"\n', "sites.battery.cycler_idn: not a regular"),
    ('[sites.engine]\ndyno_ak = "tcp://127.0.0.1:1"\n', "needs both dyno_ak and dyno_can"),
    ('[sites.engine]\ndyno_watchdog_s = 0.1\n', "sites.engine.dyno_watchdog_s"),
    ('[sites.battery]\ncycler_watchdog_s = 0.2\n', "cycler_watchdog_s: must be 0 (not set) or "
     "at least 0.5 s"),
])
def test_a_bad_rig_key_is_one_line_and_exit_2_without_probing(tmp_path, capsys, toml, problem):
    path = tmp_path / "site.toml"
    path.write_text(toml)
    assert cli.main(["check", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and problem in err and "Traceback" not in err


@pytest.mark.parametrize(("toml", "problem"), [
    ("[ilc]\nkp = 1e300\n", "ilc.kp: 1e+300 is not a learning gain"),
    ("[ilc.override.P_gen]\nkd = -5.0\n", "ilc.override.P_gen.kd: -5 is not a learning gain"),
    ("[links.P_gen]\nnoise_std = 1e300\n", "links.P_gen.noise_std: 1e+300 W is beyond"),
    ('[campaign]\nname = "a\\u0000b"\n', "campaign.name: 'a\\x00b' must be a plain name"),
    ('[campaign]\nname = "x/+/#"\n', "campaign.name"),
    ("[safety]\nheartbeat_s = 0.001\n", "safety.heartbeat_s: 0.001 s is outside 0.01-10 s"),
])
def test_absurd_gains_noise_names_and_bounds_are_one_line_and_exit_2(tmp_path, capsys, toml,
                                                                    problem):
    path = tmp_path / "absurd.toml"
    path.write_text(toml)
    assert cli.main(["check", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and problem in err and "Traceback" not in err, err

