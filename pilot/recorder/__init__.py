"""Flight recording: MCAP files of RC frames, switch events and the shared variables, on one
clock, crash-safe (`Recorder`), and their recovery and reading (`recover`, `read_recording`).
Pure pilot code: numpy and mcap only (opencv optional, for JPEG frames)."""

from pilot.recorder.reader import (Recording, RecordingError, RecoveryReport, read_recording, recover,
                                   scan)
from pilot.recorder.writer import METADATA_NAME, Recorder, RecorderStats, RecorderTask

__all__ = ["METADATA_NAME", "Recorder", "RecorderStats", "RecorderTask", "Recording", "RecordingError",
           "RecoveryReport", "read_recording", "recover", "scan"]
