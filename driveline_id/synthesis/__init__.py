"""Controller synthesis from fitted driveline models (chapters 5 and 6).

* :mod:`.lqg` -- LQ with cross term, reference augmentation, LTR Kalman gain,
  loop transfer ``F_y G``, margins, closed-loop poles;
* :mod:`.design_model` -- the linear Model 1 designed on, the transmission split,
  the params' parameters at a gear;
* :mod:`.speed` -- speed controller with active damping and RQV feel (ch. 5);
* :mod:`.rqv` -- the RQV reference controller (5.1) it is compared with;
* :mod:`.speed_example` -- the simulations of Example 5.1;
* :mod:`.gearshift` -- gear-shift controller driving the transmission torque to
  zero (ch. 6);
* :mod:`.shift_example` -- the simulations of Example 6.1;
* :mod:`.design_report` -- the document entries and plots both designs report alike;
* :mod:`.closedloop` -- simulated plants, closed-loop simulation;
* :mod:`.plots` -- pole-zero maps, loop transfers, simulated runs;
* :mod:`.discrete` -- the designs sampled for an ECU (ZOH observer, sampled LQ);
* :mod:`.sampled_loop` -- margins, sensitivity and Nyquist of the sampled loops;
* :mod:`.verify` -- sample-and-hold closed loop on any params file's plant;
* :mod:`.ecu` -- the ``discrete`` section of the controller document;
* :mod:`.schedule` -- designs for every gear (gain schedule);
* :mod:`.export_c` -- the sampled controller as C99 source.

:func:`.speed.synthesise_speed` and :func:`.gearshift.synthesise_gearshift` run a whole
design and return the ``drvid.controller/2`` document (docs/file-formats.md).
"""
