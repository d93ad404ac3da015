"""Pure control core: plain functions and classes, no I/O, no clocks, no logging.

Everything here takes ``dt_s`` (or a state) and returns values, so a
closed-loop test is a for-loop over ``step`` calls.
"""
