"""What both ends of facecast agree on: MPEG-4 tables, the ``.fap`` format, wire messages and
vertex-delta codecs. Pure: no sockets, no files; depends on numpy and msgpack only."""

from protocol.errors import (
    CloseCode,
    CodecError,
    FapFileError,
    ProtocolError,
    TableError,
    WireError,
)
from protocol.faps import FAPS, NUM_FAPS, Fap, Fapu, fap, fap_index
from protocol.feature_points import FEATURE_POINTS, FeaturePoint, fp
from protocol.frame import Expression, FapFrame, Viseme

__all__ = [
    "FAPS",
    "FEATURE_POINTS",
    "NUM_FAPS",
    "CloseCode",
    "CodecError",
    "Expression",
    "Fap",
    "FapFileError",
    "FapFrame",
    "Fapu",
    "FeaturePoint",
    "ProtocolError",
    "TableError",
    "Viseme",
    "WireError",
    "fap",
    "fap_index",
    "fp",
]
