"""Module-level task functions for tests/test_executors.py (workers import them by name)."""
import math
import os
import time


def square_root_digits(x):
    """A float that depends on every bit of the computation."""
    return math.sqrt(x) * math.pi + math.exp(-x)


def sleep_then_return(seconds):
    time.sleep(seconds)
    return seconds


def fail_on_two(x):
    if x == 2:
        raise ValueError("two is refused")
    return x


def die_on_one(x):
    if x == 1:
        os._exit(3)
    return x
