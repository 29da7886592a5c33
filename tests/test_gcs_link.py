"""``--gcs`` (issue 13 §4): the address it takes, and what it refuses (no socket, no process)."""

from __future__ import annotations

import argparse

import pytest

from hfv.run import main as run_main
from onboard.process import build_parser, gcs_address


@pytest.mark.parametrize("text, address", [
    ("udp:127.0.0.1:14550", ("127.0.0.1", 14550)),
    ("udpout:10.0.0.2:14551", ("10.0.0.2", 14551)),
    ("127.0.0.1:14552", ("127.0.0.1", 14552)),
    ("udp::14553", ("127.0.0.1", 14553)),
])
def test_gcs_address_takes_mavproxys_spelling_and_host_port(text, address):
    assert gcs_address(text) == address


@pytest.mark.parametrize("text", ["udp:127.0.0.1:0", "udp:nohost", "udp:1.2.3.4:70000", ""])
def test_gcs_address_refuses_what_cannot_be_sent_to(text):
    with pytest.raises(argparse.ArgumentTypeError):
        gcs_address(text)


def test_onboard_takes_several_gcs_addresses():
    args = build_parser().parse_args(["--gcs", "udp:127.0.0.1:14550", "--gcs", ":14551"])
    assert args.gcs == [("127.0.0.1", 14550), ("127.0.0.1", 14551)] and not args.gcs_all


def test_run_refuses_gcs_all_without_gcs(capsys):
    with pytest.raises(SystemExit) as exc:
        run_main(["--gcs-all"])
    assert exc.value.code == 2 and "--gcs-all needs --gcs" in capsys.readouterr().err
