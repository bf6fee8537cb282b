"""README blocks written by the commands that measured them."""

from __future__ import annotations

import pytest

from pinkp.errors import InputError
from pinkp.markdown import write_block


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
