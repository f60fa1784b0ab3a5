"""The pure signal-processing core: numpy, scipy and numba only.

No CAN, no files, no wall clock. Time enters as sample indices and a sample rate, passed in.
The live processes, replay, reports and tests all call these functions unchanged.
"""
