"""The network stand-ins (the fake UR controller, the Franka shim) serve loopback only.

Any ``--host`` outside 127.0.0.0/8 and ``::1`` (a name is resolved first) is refused with a
one-line error naming the address and exit status 2, unless ``--allow-remote`` is given (then a
one-line warning). The check is a pure function, tested here without any extra; the CLI tests
refuse before anything heavy loads, so the Franka shim's runs without franky-sim too. Only the
``--host auto`` start of the shim needs the ``franka-sim`` extra.
"""

from __future__ import annotations

import importlib.util
import subprocess
import sys

import pytest

from adaptforce.robots.fake_ur.launch import free_loopback_host
from adaptforce.robots.franka_sim_shim.launch import loopback_candidates
from adaptforce.robots.loopback import NonLoopbackHost, check_listen_host, is_loopback_address, resolve_listen_host

LOOPBACK = ["127.0.0.1", "127.0.0.2", "127.45.6.7", "127.255.255.254", "::1", "[::1]", "::ffff:127.0.0.1",
            "localhost"]
# 192.0.2.0/24 and 2001:db8::/32 are documentation ranges: never a real machine's address.
REMOTE = ["0.0.0.0", "192.0.2.10", "10.1.2.3", "128.0.0.1", "126.255.255.255", "::", "2001:db8::5",
          "fe80::1%lo", "::ffff:192.0.2.10"]


@pytest.mark.parametrize("host", LOOPBACK)
def test_loopback_addresses_and_names_are_accepted(host):
    assert check_listen_host(host) is None
    assert check_listen_host(host, allow_remote=True) is None  # nothing to warn about


def test_localhost_is_resolved_not_trusted_by_name():
    addresses = resolve_listen_host("localhost")
    assert addresses and all(is_loopback_address(a) for a in addresses)
    assert resolve_listen_host("[::1]") == ("::1",)


@pytest.mark.parametrize("host", REMOTE)
def test_other_addresses_are_refused_with_a_one_line_error_naming_them(host):
    with pytest.raises(NonLoopbackHost) as err:
        check_listen_host(host)
    message = str(err.value)
    assert host in message and "\n" not in message and "--allow-remote" in message


@pytest.mark.parametrize("host", REMOTE)
def test_allow_remote_lets_them_through_with_a_one_line_warning(host):
    warning = check_listen_host(host, allow_remote=True)
    assert warning is not None and host in warning and "\n" not in warning


@pytest.mark.parametrize("host", ["", "   ", "no-such-host.invalid"])
def test_empty_or_unresolvable_hosts_are_refused_even_with_allow_remote(host):
    for allow in (False, True):
        with pytest.raises(NonLoopbackHost) as err:
            check_listen_host(host, allow_remote=allow)
        assert "\n" not in str(err.value)


def test_free_loopback_host_passes_the_check():
    assert check_listen_host(free_loopback_host()) is None


def test_auto_candidates_are_checked_one_by_one():
    got = loopback_candidates(["127.0.0.2", "127.0.0.3", "192.0.2.1", "127.0.0.4"])
    assert [next(got), next(got)] == ["127.0.0.2", "127.0.0.3"]
    with pytest.raises(NonLoopbackHost, match=r"--host auto offered 192\.0\.2\.1"):
        next(got)
    warned: list[str] = []
    allowed = list(loopback_candidates(["127.0.0.2", "192.0.2.1"], allow_remote=True, warn=warned.append))
    assert allowed == ["127.0.0.2", "192.0.2.1"]
    assert len(warned) == 1 and "192.0.2.1" in warned[0]


def test_auto_candidates_stay_lazy():
    # franky-sim offers 16 million candidates; the check must not walk them up front.
    def endless():
        n = 0
        while True:
            n += 1
            yield f"127.0.{n // 256 % 256}.{n % 256}"

    got = loopback_candidates(endless())
    assert next(got) == "127.0.0.1"


def _run(module: str, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", module, *args], capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize(("module", "prog"), [("adaptforce.robots.fake_ur", "fake_ur"),
                                              ("adaptforce.robots.franka_sim_shim", "franka_sim_shim")])
def test_cli_refuses_a_remote_host_with_exit_status_2(module, prog):
    proc = _run(module, "--host", "192.0.2.10")
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert proc.stdout == ""  # never reported ready
    lines = proc.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"{prog}: error: ") and "192.0.2.10" in lines[0], proc.stderr


def test_fake_ur_cli_with_allow_remote_warns_then_tries_the_address():
    # 192.0.2.10 is on no interface: the warning comes first, then the bind fails (exit 1), so
    # nothing is ever served to a network from this test.
    proc = _run("adaptforce.robots.fake_ur", "--host", "192.0.2.10", "--allow-remote")
    lines = proc.stderr.splitlines()
    assert lines[0].startswith("fake_ur: warning: ") and "192.0.2.10" in lines[0] and "--allow-remote" in lines[0]
    assert proc.returncode == 1 and "cannot listen on 192.0.2.10" in proc.stderr
    assert proc.stdout == ""


@pytest.mark.franka_sim
@pytest.mark.slow
def test_franka_shim_auto_serves_a_loopback_address():
    missing = [m for m in ("franky", "franky_sim", "mujoco") if importlib.util.find_spec(m) is None]
    if missing:
        pytest.fail(f"{', '.join(missing)} not installed: pip install 'adaptforce[franka-sim]'", pytrace=False)
    from adaptforce.robots.franka_sim_shim.launch import start_franka_sim

    with start_franka_sim(host="auto") as shim:
        assert is_loopback_address(shim.host), shim.output
        assert not any("warning" in line for line in shim.output), shim.output
