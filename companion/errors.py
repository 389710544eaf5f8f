# Charter: the error hierarchy. Each error says whose fault it is and carries structured
# fields; the CLI turns any of them into one line on stderr and the documented exit code.
"""Errors raised by the companion, each with the exit code the CLI uses for it.

Exit codes
----------
0  flight completed / command succeeded
1  internal error (a bug: please report the traceback)
2  bad input: configuration or command line (:class:`ConfigError`)
3  no autopilot, or the link to it was lost (:class:`LinkTimeout`, :class:`LinkClosed`)
4  the autopilot refused or took over (:class:`AutopilotRejected`, :class:`OffboardLost`)
5  the flight could not be completed (:class:`FlightAborted`)
"""

from __future__ import annotations


class CompanionError(Exception):
    """Base of every error the companion reports to a user without a traceback."""

    exit_code: int = 1

    def one_line(self) -> str:
        """The message the CLI prints (one line, no traceback)."""
        return " ".join(str(self).split())


class ConfigError(CompanionError):
    """The scenario or the command line is wrong: the user's fault.

    Parameters
    ----------
    key_path : str
        Dotted path of the offending key, e.g. ``guidance.fov_deg``.
    problem : str
        What is wrong, e.g. ``must be in (0, 90)``.
    value : object, optional
        The offending value, shown as ``got <value>``.
    """

    exit_code = 2
    _NO_VALUE = object()

    def __init__(self, key_path: str, problem: str, value: object = _NO_VALUE):
        self.key_path = key_path
        self.problem = problem
        self.value = None if value is ConfigError._NO_VALUE else value
        text = f"{key_path}: {problem}"
        if value is not ConfigError._NO_VALUE:
            text += f", got {value!r}" if isinstance(value, str) else f", got {value}"
        super().__init__(text)


class InfeasibleGeometry(ConfigError):
    """Every key is valid but the geometry cannot be flown: eq. 1 (the first beacon out of
    view at the start) or a clearance Algorithm 1 cannot give. A bad input to ``plan``; a
    point marked infeasible, not an error, to ``sweep``."""


class LinkTimeout(CompanionError):
    """No autopilot answered, or its heartbeat stopped: the link's fault.

    Parameters
    ----------
    what : str
        What was awaited (``heartbeat``, ``COMMAND_ACK``...).
    timeout_s : float
        How long we waited, seconds.
    url : str
        The MAVLink connection URL.
    hint : str
        What to check, if anything is known.
    """

    exit_code = 3

    def __init__(self, what: str, timeout_s: float, url: str, hint: str = ""):
        self.what, self.timeout_s, self.url, self.hint = what, timeout_s, url, hint
        super().__init__(f"no {what} from the autopilot on {url} within {timeout_s:g} s"
                         + (f"; {hint}" if hint else ""))


class LinkClosed(CompanionError):
    """The stream link (TCP, serial) was closed under us: the link's fault.

    Parameters
    ----------
    url : str
        The MAVLink connection URL.
    detail : str
        What the operating system said.
    """

    exit_code = 3

    def __init__(self, url: str, detail: str):
        self.url, self.detail = url, detail
        super().__init__(f"the link to the autopilot ({url}) was closed: {detail}")


class AutopilotRejected(CompanionError):
    """The autopilot refused a command or a mode: the autopilot's decision.

    Parameters
    ----------
    command : str
        The command or mode asked for.
    result : str
        The autopilot's answer (MAV_RESULT name or the mode it stayed in).
    reason : str
        What the autopilot said about it (its warning STATUSTEXTs around the refusal,
        joined by "; "; see :mod:`companion.core.refusal`), or "".
    """

    exit_code = 4

    def __init__(self, command: str, result: str, reason: str = ""):
        self.command, self.result, self.reason = command, result, reason
        super().__init__(f"autopilot rejected {command}: {result}"
                         + (f' (it said: "{reason}")' if reason else ""))


class UnsupportedAutopilot(CompanionError):
    """The autopilot found is not one this version can fly (the autopilot's side).

    Parameters
    ----------
    autopilot : str
        MAV_AUTOPILOT name from its HEARTBEAT.
    """

    exit_code = 4

    def __init__(self, autopilot: str):
        self.autopilot = autopilot
        super().__init__(f"the autopilot is {autopilot}; this version flies PX4 (OFFBOARD) "
                         "and ArduPilot Copter (GUIDED) only")


class OffboardLost(CompanionError):
    """The autopilot left OFFBOARD (or ArduCopter's GUIDED) mid-flight (pilot takeover or
    failsafe).

    Parameters
    ----------
    mode : str
        The mode the autopilot is now in.
    t_s : float
        Autopilot time at which it was noticed, seconds.
    control_mode : str
        The mode it left.
    why : str
        What the companion knows of the cause (e.g. its own loop stalled), or "".
    """

    exit_code = 4

    def __init__(self, mode: str, t_s: float, control_mode: str = "OFFBOARD", why: str = ""):
        self.mode, self.t_s, self.control_mode, self.why = mode, t_s, control_mode, why
        super().__init__(f"autopilot left {control_mode} (now {mode}) at t={t_s:.2f} s"
                         f"{' ' + why if why else ''}; stopped commanding")


class FlightAborted(CompanionError):
    """The flight ended before completion for a reason the companion decided on.

    Parameters
    ----------
    reason : str
        Why, in words.
    """

    exit_code = 5

    def __init__(self, reason: str):
        self.reason = reason
        super().__init__(f"flight aborted: {reason}")


class BadSetpoint(FlightAborted):
    """The flight loop computed a setpoint that is not finite: refused by the packer, never
    sent (a bug, or a value that got past the checks at the edge).

    Parameters
    ----------
    pos_ned_m, vel_ned_m_s : tuple of float
    yaw_rate_rad_s : float
    """

    def __init__(self, pos_ned_m, vel_ned_m_s, yaw_rate_rad_s):
        self.pos_ned_m, self.vel_ned_m_s, self.yaw_rate_rad_s = pos_ned_m, vel_ned_m_s, yaw_rate_rad_s
        super().__init__(f"setpoint not finite (position {pos_ned_m}, velocity {vel_ned_m_s}, "
                         f"yaw rate {yaw_rate_rad_s}); not sent")
