"""A fault-injection FMU for the master's failure tests (built with pythonfmu by the tests)."""
