"""FMI plumbing shared by every FMU: declarative variable tables and the guarded slave base."""
