"""The wire: the DBC (protocols/hil.dbc) and everything derived from it - codecs, quantisation,
column decoding of many frames, counter unwrapping and bus-load arithmetic."""
