"""Signing keys from a passphrase, derived as MAVProxy and QGroundControl do (issue 13 §3)."""

from __future__ import annotations

import getpass
import hashlib

import pytest

from ground.station import main as ground_main
from hil.link import load_key, load_passphrase, passphrase_key

PHRASE = "correct-horse-battery-staple"


def _phrase_file(tmp_path, text=PHRASE + "\n", mode=0o600):
    path = tmp_path / "passphrase"
    path.write_text(text)
    path.chmod(mode)
    return path


def test_the_key_is_sha256_of_the_passphrase_as_mavproxy_derives_it():
    assert passphrase_key(PHRASE) == hashlib.sha256(PHRASE.encode("ascii")).digest()
    signing = pytest.importorskip("MAVProxy.modules.mavproxy_signing")
    # MAVProxy's own derivation (its method does not use its module state)
    assert passphrase_key(PHRASE) == signing.SigningModule.passphrase_to_key(None, PHRASE)
    with pytest.raises(ValueError):
        passphrase_key("")


def test_keygen_from_a_passphrase_file_writes_that_key(tmp_path, capsys):
    key_file = tmp_path / "command.key"
    assert ground_main(["keygen", str(key_file), "--passphrase-file",
                        str(_phrase_file(tmp_path))]) == 0
    assert load_key(key_file) == passphrase_key(PHRASE)
    assert "MAVProxy" in capsys.readouterr().out


def test_keygen_asks_twice_at_the_prompt_and_refuses_two_different_answers(tmp_path,
                                                                             monkeypatch):
    answers = iter([PHRASE, PHRASE, PHRASE, "something-else"])
    monkeypatch.setattr(getpass, "getpass", lambda prompt="": next(answers))
    key_file = tmp_path / "a.key"
    assert ground_main(["keygen", str(key_file), "--passphrase"]) == 0
    assert load_key(key_file) == passphrase_key(PHRASE)
    assert ground_main(["keygen", str(tmp_path / "b.key"), "--passphrase"]) == 2
    assert not (tmp_path / "b.key").exists()


@pytest.mark.parametrize("text, mode, message", [
    (PHRASE + "\n", 0o644, "owner only"),
    ("\n", 0o600, "no passphrase"),
    ("", 0o600, "no passphrase"),
])
def test_a_bad_passphrase_file_is_refused_with_the_reason(tmp_path, capsys, text, mode,
                                                          message):
    path = _phrase_file(tmp_path, text, mode)
    with pytest.raises((PermissionError, ValueError), match=message):
        load_passphrase(path)
    assert ground_main(["keygen", str(tmp_path / "k"), "--passphrase-file", str(path)]) == 2
    assert message in capsys.readouterr().err


def test_a_passphrase_keeps_its_spaces_but_not_its_line_end(tmp_path):
    assert load_passphrase(_phrase_file(tmp_path, " two words \r\nrest\n")) == " two words "


def test_inject_takes_a_key_file_or_a_passphrase_not_both(tmp_path):
    with pytest.raises(SystemExit) as exit_:
        ground_main(["inject", "airframe", "damage", "--severity", "0.6", "--key-file", "k",
                     "--passphrase-file", "p"])
    assert exit_.value.code == 2
    assert ground_main(["inject", "airframe", "damage", "--severity", "0.6",
                        "--passphrase-file", str(tmp_path / "missing")]) == 2
