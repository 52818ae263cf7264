"""RC protocols: one frame type (`RcFrame`), SBUS and CRSF codecs and stream parsers."""

from pilot.rc.frame import NUM_CHANNELS, RcFrame

__all__ = ["NUM_CHANNELS", "RcFrame"]
