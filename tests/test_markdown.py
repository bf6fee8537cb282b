"""README blocks written by the commands that measured them."""

from __future__ import annotations

import json

import pytest

from pinkp.errors import InputError
from pinkp.markdown import publish, write_block


def test_write_block_replaces_only_its_block(tmp_path):
    path = tmp_path / "README.md"
    path.write_text(
        "intro\n<!-- t:start -->\nold\n<!-- t:end -->\n<!-- u:start -->\nkeep\n<!-- u:end -->\n"
    )
    write_block(path, "t", "| a |\n|---|")
    assert path.read_text() == (
        "intro\n<!-- t:start -->\n| a |\n|---|\n<!-- t:end -->\n"
        "<!-- u:start -->\nkeep\n<!-- u:end -->\n"
    )
    write_block(path, "t", "new")  # idempotent markers
    assert "<!-- t:start -->\nnew\n<!-- t:end -->" in path.read_text()


def test_write_block_refuses_a_file_without_the_markers(tmp_path):
    path = tmp_path / "README.md"
    path.write_text("no markers\n")
    with pytest.raises(InputError, match="t:start"):
        write_block(path, "t", "x")
    assert path.read_text() == "no markers\n"


def test_publish_prints_and_writes_what_it_is_given(tmp_path, capsys):
    readme, out = tmp_path / "README.md", tmp_path / "r.json"
    readme.write_text("<!-- t:start -->\n<!-- t:end -->\n")
    publish("| a |", {"x": [1.5]}, "t", out, readme)
    assert capsys.readouterr().out == "| a |\n"
    assert json.loads(out.read_text()) == {"x": [1.5]}
    assert readme.read_text() == "<!-- t:start -->\n| a |\n<!-- t:end -->\n"
    publish("| b |", {}, "t", None, None)  # print only
    assert capsys.readouterr().out == "| b |\n" and not (tmp_path / "None").exists()
