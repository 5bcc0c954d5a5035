"""Controller synthesis from fitted driveline models (chapters 5 and 6).

* :mod:`.lqg` -- LQ with cross term, reference augmentation, LTR Kalman gain,
  loop transfer ``F_y G``, margins, closed-loop poles;
* :mod:`.speed` -- speed controller with active damping and RQV feel (ch. 5);
* :mod:`.gearshift` -- gear-shift controller driving the transmission torque to
  zero (ch. 6);
* :mod:`.closedloop` -- design model, simulated plants, closed-loop simulation.

:func:`.speed.synthesise_speed` and :func:`.gearshift.synthesise_gearshift` run a whole
design and return the ``drvid.controller/1`` document (docs/file-formats.md).
"""
