import sys

import pytest

from train.quiet import library_output_hidden


def test_what_a_library_writes_is_dropped_when_it_succeeds(capsys):
    with library_output_hidden():
        print("Copy data and videos: 100%", file=sys.stderr)
    print("ours", file=sys.stderr)
    assert capsys.readouterr().err == "ours\n"


def test_what_a_library_wrote_is_replayed_when_it_fails(capsys):
    with pytest.raises(OSError, match="disk full"), library_output_hidden():
        print("Copying videos: 40%", file=sys.stderr)
        raise OSError("disk full")
    assert capsys.readouterr().err == "Copying videos: 40%\n"
