"""SICK LMS2xx / PLS laser scanners over RS-232/RS-422: the binary telegram protocol."""
