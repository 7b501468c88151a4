"""Sketch names from data (sortsketch.sketches.resolve_program_name): names, never paths."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from sortsketch.errors import SortsketchError
from sortsketch.language import load
from sortsketch.sketches import (
    MAX_NAME_LENGTH,
    bundled_program_names,
    load_program_name,
    resolve_program_name,
)

SECRET = "TOP-SECRET-CONTENT"


@pytest.fixture
def folder(tmp_path: Path) -> Path:
    """A recording folder next to an ``outside`` folder holding a secret sketch."""
    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / "secret.sks").write_text(f"// {SECRET}\nstates \"a\";\ntransition {{ }}\n")
    inside = tmp_path / "recordings"
    inside.mkdir()
    return inside


def refused(name: object, folder: Path) -> str:
    with pytest.raises(SortsketchError) as info:
        resolve_program_name(name, folder)
    message = str(info.value)
    assert "\n" not in message
    assert SECRET not in message
    return message


def test_a_bundled_sketch_name_resolves_to_that_name(folder: Path) -> None:
    for name in ("storytelling", "neck", "qa", "neck-reference"):
        assert resolve_program_name(name, folder) == name


def test_the_program_name_a_bundled_sketch_declares_resolves_to_its_file_stem(
    folder: Path,
) -> None:
    # neck-reference.sks declares `program neck_reference;`: that is what a run writes.
    assert load("neck-reference").name == "neck_reference"
    assert resolve_program_name("neck_reference", folder) == "neck-reference"
    assert bundled_program_names()["storytelling"] == "storytelling"


def test_a_sketch_beside_the_recording_resolves_to_its_path_before_a_bundled_one(
    folder: Path,
) -> None:
    (folder / "mine.sks").write_text("states \"a\";\ntransition { }\n")
    (folder / "qa.sks").write_text("states \"a\";\ntransition { }\n")
    assert resolve_program_name("mine", folder) == folder / "mine.sks"
    assert resolve_program_name("qa", folder) == folder / "qa.sks"


@pytest.mark.parametrize(
    "name",
    ["/proc/self/environ", "/etc/passwd", "../outside/secret.sks", "../outside/secret",
     "outside/secret", "secret.sks", "..", ".", "", "a b", "-x", "qa\n", "C:\\x", "~root"],
)
def test_a_path_or_anything_but_a_bare_identifier_is_refused(name: str, folder: Path) -> None:
    message = refused(name, folder)
    assert "is not a sketch name" in message


def test_an_over_long_name_is_refused_and_quoted_truncated(folder: Path) -> None:
    name = "a" * (MAX_NAME_LENGTH + 1)
    message = refused(name, folder)
    assert f"longer than {MAX_NAME_LENGTH} characters" in message
    assert name not in message and "'" + "a" * 37 + "...'" in message
    longest = "a" * MAX_NAME_LENGTH
    (folder / f"{longest}.sks").write_text("states \"a\";\ntransition { }\n")
    assert resolve_program_name(longest, folder) == folder / f"{longest}.sks"


@pytest.mark.parametrize(
    ("name", "kind"),
    [(None, "null"), (3, "number"), (True, "boolean"), (["qa"], "array"),
     ({"path": "/etc/passwd"}, "object")],
)
def test_a_name_that_is_not_a_string_is_refused_by_its_json_type(
    name: object, kind: str, folder: Path
) -> None:
    message = refused(name, folder)
    assert message == f"the header's program must be a sketch name, not a JSON {kind}"


def test_a_symlink_in_the_folder_pointing_outside_is_refused(folder: Path) -> None:
    os.symlink(folder.parent / "outside" / "secret.sks", folder / "secret.sks")
    message = refused("secret", folder)
    assert message == (
        "the header's program 'secret': secret.sks in the recording's folder "
        "is not a file in that folder"
    )


def test_a_dangling_symlink_or_a_folder_named_like_a_sketch_is_refused(folder: Path) -> None:
    os.symlink(folder / "nowhere.sks", folder / "dangling.sks")
    (folder / "dir.sks").mkdir()
    assert "is not a file in that folder" in refused("dangling", folder)
    assert "is not a file in that folder" in refused("dir", folder)


def test_a_symlink_to_a_sketch_in_the_same_folder_is_accepted(folder: Path) -> None:
    (folder / "real.sks").write_text("states \"a\";\ntransition { }\n")
    os.symlink("real.sks", folder / "alias.sks")
    assert resolve_program_name("alias", folder) == folder / "alias.sks"


def test_an_unknown_name_lists_the_bundled_sketches(folder: Path) -> None:
    assert refused("nosuch", folder) == (
        "the header's program 'nosuch' is neither a bundled sketch "
        "(neck, neck-reference, qa, storytelling) nor a nosuch.sks beside the recording "
        "or in its behaviour folder"  # the fixture's folder is a recordings/
    )


def test_loading_a_bundled_name_ignores_a_file_of_that_name_in_the_working_directory(
    folder: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    bundled_qa = load("qa").content_hash
    monkeypatch.chdir(tmp_path)
    (tmp_path / "qa").write_text(SECRET)
    (tmp_path / "neck").mkdir()
    with pytest.raises(SortsketchError):
        load("qa")  # load prefers the file: why names from data do not go through it
    assert load_program_name("qa", folder).content_hash == bundled_qa
    assert load_program_name("neck", folder).name == "neck"
    assert load_program_name("neck_reference", folder).filename == "neck-reference.sks"


def test_loading_a_sketch_beside_the_recording_checks_that_file(folder: Path) -> None:
    (folder / "mine.sks").write_text("program mine;\nstates \"a\", \"b\";\ntransition { }\n")
    program = load_program_name("mine", folder)
    assert (program.name, program.states) == ("mine", ("a", "b"))
    with pytest.raises(SortsketchError, match="is not a sketch name"):
        load_program_name("../outside/secret", folder)


def test_a_behaviour_folders_recordings_find_its_sketch_in_the_folder(folder: Path) -> None:
    behaviour = folder.parent  # the fixture's folder is a recordings/ beside outside/
    (behaviour / "mine.sks").write_text("program mine;\nstates \"a\";\ntransition { }\n")
    assert resolve_program_name("mine", folder) == behaviour / "mine.sks"
    assert load_program_name("mine", folder).name == "mine"
    (folder / "mine.sks").write_text("program mine;\nstates \"b\";\ntransition { }\n")
    assert resolve_program_name("mine", folder) == folder / "mine.sks"  # beside it first
    # only a behaviour folder's recordings/ looks one level up
    elsewhere = behaviour / "elsewhere"
    elsewhere.mkdir()
    message = refused("mine", elsewhere)
    assert message.endswith("nor a mine.sks beside the recording")
    assert "behaviour folder" in refused("nothing", folder)


def test_a_link_out_of_the_behaviour_folder_is_refused(folder: Path) -> None:
    os.symlink(folder.parent / "outside" / "secret.sks", folder.parent / "sneaky.sks")
    message = refused("sneaky", folder)
    assert "sneaky.sks in the behaviour folder is not a file in that folder" in message
