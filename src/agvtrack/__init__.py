"""agvtrack: trajectory-tracking control of differential-drive autonomous ground vehicles."""

from agvtrack._env_registration import register_when_gymnasium_is_imported as _register_env

__version__ = "0.1.0"

# gymnasium.make("agvtrack/Tracking-v0") works after this import, which imports no Gymnasium
_register_env()
