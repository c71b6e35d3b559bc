"""hilo.canbus: the only package that imports python-can and cantools.

Motors are ODrive axes speaking CANSimple (arbitration id ``node_id << 5 | cmd``), described by the
vendor's DBC (``hilo_proto/odrive-cansimple-0.6.10.dbc``). Modules:

``cansimple``  codec through cantools: ``encode(msg) -> Frame``, ``decode(Frame) -> msg | None``,
               typed messages (``SetInputVel``, ``SetInputTorque``, ``SetControllerMode``,
               ``SetAxisState``, ``SetLimits``, ``Estop``, ``ClearErrors``, ``Heartbeat``,
               ``EncoderEstimates``, ``ErrorStatus``, ``Torques``, ``Request`` (RTR)), enums ``Cmd``,
               ``AxisState``, ``ControlMode``, ``InputMode``, ``AxisError``; ``arbitration_id``,
               ``to_can_message`` / ``from_can_message``.
``interfaces`` ``CanConfig(interface="virtual"|"remote"|"socketcan", channel, host="127.0.0.1",
               port, bitrate)``, ``open_bus(config) -> can.BusABC`` (``CanConfigError`` on a bad
               config); the loopback inter-process bus: ``RemoteCanServer(port=0).start()`` (thread)
               or ``spawn_remote_server(port=0)`` (child process), each with ``.port`` and
               ``.client_config()``; CLI ``python -m hilo.canbus.interfaces serve --port N``.
``actuator``   ``Actuator`` (ABC, SI units at the output shaft): ``arm(ControlKind, setpoint=0)``,
               ``disarm()``, ``set_velocity(rad/s)``, ``set_torque(N m)``, ``feed_watchdog()``,
               ``clear_errors()``, ``estop()``, ``estimate() -> AxisEstimate | None``,
               ``status() -> AxisStatus | None``. ``CanSimpleNetwork(bus, clock)`` (or
               ``CanSimpleNetwork.open(CanConfig)``) owns the bus: ``axis(node_id, gear_ratio=1,
               direction=+-1) -> ODriveCanSimpleActuator``; received frames are dispatched by
               ``poll()`` (caller's thread) or ``start_reader()`` (a thread); ``close()``.
``odrive_emulator``  ``ODriveAxisConfig``, ``ODriveAxisEmulator`` / ``ODriveEmulator`` (pure,
               ``receive(frame, t)`` and ``step(t)`` return frames to send), ``EmulatorRunner``
               (real time on a bus, a thread), CLI ``python -m hilo.canbus.odrive_emulator``.

How ``hilo drive`` wires it (``hilo.drive.controller``)::

    net = CanSimpleNetwork.open(CanConfig(interface="socketcan", channel="can0"))
    left, right = net.axis(0), net.axis(1, direction=-1)      # mirrored right motor
    drive = DriveController(left, right, DriveConfig())
    net.start_reader()                                         # or net.poll() before each tick
    drive.start(time.monotonic())                              # arms at a tick that hears both axes
    # on each cmd sample:   drive.command(v, w, time.monotonic())
    # at 100 Hz:            status = drive.tick(time.monotonic())  -> publish status.odometry
    #                       (while status.estimates_fresh; status.phase / .fault: armed, refused, ...)
    # clean shutdown:       tick until standstill is held (hilo.drive.service.ramp_to_standstill),
    #                       then drive.stop(); net.close()
"""
