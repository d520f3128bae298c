"""Two-port time-delay passivity (TDPA) over the exo <-> hand channel.

After Ryu, Kwon & Hannaford 2004 ("Stable teleoperation with time-domain passivity control",
IEEE T-RA 20(2)) and Artigas, Ryu & Preusche 2010 ("Time domain passivity control for
position-position teleoperation architectures", Presence 19(5)): the communication channel,
delays and losses included, is a two-port. Each side splits the power at its own port into
the energy entering the channel (``E_in``) and leaving it (``E_out``), sends its ``E_in`` to
the other side with every packet, and keeps what it outputs below what the other side put in::

    exo (master, impedance causality: velocity in, torque out)
        W_m(n) = E_in_hand(received) + K_m - E_out_exo(n)  >= 0    enforced on the torque
    hand (slave, admittance causality: position target out, force measured)
        W_s(n) = E_in_exo(received) + K_s - E_out_hand(n)  >= 0    enforced on the target

The received ``E_in`` is a monotone, cumulative number, so a late or lost packet only makes
the budget smaller (a newer packet carries all of it): delay and loss are covered without
knowing them. ``K`` is input energy a side keeps for itself, up to its reserve (the rest goes
to the other side), so ``E_out_m + E_out_s <= E_in_m + E_in_s``: the channel is passive. The
exo keeps ``MASTER_RESERVE_J`` (30 uJ): its one-step prediction is cautious until the port is
identified, and with no reserve it refused the first resisting torque at a contact, so the
operator did no work against it, the hand got no budget and the finger went through the wall.
With ``port_floor`` the exo also never spends more than its own one-port budget (a remote side
whose energy is wrong can then only make it more cautious).
Energies of the hand are in its own units, scaled by the channel's power scaling (the
force-reflection gain) where they are compared with the exo's.

The exo side uses the one-port controller's law (``teleop.passivity``) with ``W_m`` as its
budget. The hand side is the position-type PC: a target step ``dq`` that would put more
than ``W_s`` into the environment, ``F dq > W_s``, is shortened to ``W_s / F`` (the hand
stays where it is without budget and catches up when energy arrives: the known position
drift of TDPA, bounded by the operator's motion). Its observer books the trapezoid
``(F(n-1) + F(n)) / 2 (q(n) - q(n-1))``, exact for a spring at the target, or with
``held_force`` ``F(n-1) (q(n) - q(n-1))``, exact for a stepwise target handed to a device's own
position loop; several coordinates may form one port (``groups``: the SVH channels of a finger).
On the nodes: ``teleop.nodes.channel_ports``.
"""

from __future__ import annotations

import numpy as np

from teleop.errors import TeleopConfigError
from teleop.passivity import PassivityConfig, PassivityController


def _keep(step_in_j: np.ndarray, budget_j: np.ndarray, reserve_j) -> np.ndarray:
    """The part of this step's input energy a side keeps to bring its budget up to its
    reserve (n,) [J] (the rest is handed to the other side)."""
    return np.minimum(np.maximum(step_in_j, 0.0), np.maximum(reserve_j - budget_j, 0.0))


#: input energy the exo side keeps for itself before handing the rest to the hand [J]
MASTER_RESERVE_J = 3e-5


class MasterPort:
    """The exo side: ``filter(q_rad, f_nm, remote_in_j, dt_s)`` with ``remote_in_j`` the
    hand's newest received ``E_in`` (in exo units); ``energy_in_j`` is what to send."""

    def __init__(self, dt_s: float, n_ports: int = 5, config: PassivityConfig | None = None,
                 reserve_j: float = MASTER_RESERVE_J, port_floor: bool = True) -> None:
        self.pc = PassivityController(dt_s, n_ports, config)
        self.reserve_j, self.port_floor = float(reserve_j), bool(port_floor)
        self.n_ports = n_ports
        self.kept_j = np.zeros(n_ports)
        self.remote_in_j = np.zeros(n_ports)

    @property
    def energy_j(self) -> np.ndarray:
        """The exo port's own energy (in - out), the one-port quantity."""
        return self.pc.energy_j

    @property
    def energy_in_j(self) -> np.ndarray:
        """The input energy handed to the channel (kept repairs excluded) [J]."""
        return self.pc.observer.energy_in_j - self.kept_j

    @property
    def channel_budget_j(self) -> np.ndarray:
        """``W_m``: what the hand put in (received) plus what was kept, less what went out [J]."""
        return self.remote_in_j + self.kept_j - self.pc.observer.energy_out_j

    @property
    def budget_j(self) -> np.ndarray:
        """What the torque may spend: ``W_m``, and with ``port_floor`` never more than the
        one-port budget of the exo port itself (a remote side whose energy is wrong, e.g. a
        torque estimated from currents, can then only make the exo more cautious)."""
        w = self.channel_budget_j
        return np.minimum(w, self.pc.budget_j) if self.port_floor else w

    def observe(self, q_rad, remote_in_j, dt_s: float | None = None) -> None:
        """Book the last step (every cycle, used command or not) and take in ``remote_in_j``."""
        pc = self.pc
        remote = pc.observer.vector(remote_in_j, "remote E_in [J]")
        before = self.channel_budget_j
        pc.observe(q_rad, pc.dt_s if dt_s is None else float(dt_s))
        self.kept_j += _keep(pc.observer.step_in_j, before, self.reserve_j)
        self.remote_in_j = np.maximum(self.remote_in_j, remote)  # monotone: an old packet never lowers it

    def filter(self, q_rad, f_nm, remote_in_j, dt_s: float | None = None) -> np.ndarray:
        """Observe, then the torque to apply (n,) [N m] within the channel budget."""
        pc = self.pc
        dt = pc.dt_s if dt_s is None else float(dt_s)
        f = pc.observer.vector(f_nm, "f [N m]")
        self.observe(q_rad, remote_in_j, dt)
        return pc.control(f, self.budget_j, dt)

    def applied(self, tau_nm) -> None:
        self.pc.applied(tau_nm)


class SlavePort:
    """The hand side, position-type PC: ``position(q_cmd, force, remote_in_j)`` gives the
    target to apply; ``observe(q, force)`` books what happened (``force``: what the hand
    applies to the environment, positive along ``q``). ``groups`` (m,) maps each of the m
    position coordinates to its port (default: one port each): a port's energy is the sum
    over its coordinates, and an overspending step is shortened on all of them alike.

    ``held_force``: how a step is booked. False (default): the trapezoid
    ``(F(n-1) + F(n)) / 2 dq``, exact when the environment's force follows the position at
    once (a spring at the target, the sweep's plant). True: ``F(n-1) dq``, exact for a
    piecewise-constant target handed to a device's own position loop, whose force cannot jump
    with the target (the SVH); then the shortening ``F dq <= W`` is exact too."""

    def __init__(self, n_ports: int, enabled: bool = True, reserve_j: float = 0.0, groups=None,
                 held_force: bool = False) -> None:
        if int(n_ports) < 1:
            raise TeleopConfigError(f"SlavePort: n_ports must be >= 1, got {n_ports!r}")
        n = self.n_ports = int(n_ports)
        self.groups = np.arange(n) if groups is None else np.asarray(groups, dtype=int).reshape(-1)
        if self.groups.size < 1 or self.groups.min() < 0 or self.groups.max() >= n:
            raise TeleopConfigError(f"SlavePort: groups must be port indices 0..{n - 1}, got {groups!r}")
        self.enabled, self.reserve_j, self.held_force = enabled, float(reserve_j), bool(held_force)
        self.energy_out_j, self.kept_j, self.remote_in_j = np.zeros(n), np.zeros(n), np.zeros(n)
        self._energy_in_j = np.zeros(n)
        self.q_rad: np.ndarray | None = None
        self.force = np.zeros(self.groups.size)
        self.limited = np.zeros(n, dtype=bool)

    def _sum(self, x: np.ndarray) -> np.ndarray:
        """Per port, the sum over its coordinates (n_ports,)."""
        return np.bincount(self.groups, weights=x, minlength=self.n_ports)

    @property
    def energy_in_j(self) -> np.ndarray:
        return self._energy_in_j - self.kept_j

    @property
    def budget_j(self) -> np.ndarray:
        return self.remote_in_j + self.kept_j - self.energy_out_j

    def position(self, q_cmd, force, remote_in_j, dt_s: float | None = None) -> np.ndarray:
        """The target (m,) [rad]: ``q_cmd`` or, where a port's step would overspend, a
        shorter step of that port's coordinates."""
        q_cmd = np.asarray(q_cmd, dtype=float)
        self.remote_in_j = np.maximum(self.remote_in_j, np.asarray(remote_in_j, dtype=float))
        if self.q_rad is None or not self.enabled:
            self.limited = np.zeros(self.n_ports, dtype=bool)
            return q_cmd
        dq = q_cmd - self.q_rad
        out_j = self._sum(np.asarray(force, dtype=float) * dq)
        budget = np.maximum(self.budget_j, 0.0)
        over = out_j > budget
        scale = np.ones(self.n_ports)
        scale[over] = budget[over] / out_j[over]
        self.limited = over
        return self.q_rad + scale[self.groups] * dq

    def observe(self, q_rad, force) -> None:
        q, f = np.asarray(q_rad, dtype=float), np.asarray(force, dtype=float)
        if self.q_rad is not None:
            f_step = self.force if self.held_force else 0.5 * (self.force + f)
            e_in = -self._sum(f_step * (q - self.q_rad))  # into the channel from the environment
            before = self.budget_j
            self.kept_j += _keep(e_in, before, self.reserve_j)
            self._energy_in_j += np.maximum(e_in, 0.0)
            self.energy_out_j += np.maximum(-e_in, 0.0)
        self.q_rad, self.force = q.copy(), f.copy()


class TwoPortChannel:
    """Both ends of one channel (for simulations and lockstep runs on one machine)."""

    def __init__(self, dt_s: float, n_ports: int, config: PassivityConfig | None = None) -> None:
        self.master = MasterPort(dt_s, n_ports, config)
        self.slave = SlavePort(n_ports, enabled=(config or PassivityConfig()).enabled)
