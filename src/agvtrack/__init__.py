"""agvtrack: trajectory-tracking control of differential-drive autonomous ground vehicles."""

__version__ = "0.1.0"
