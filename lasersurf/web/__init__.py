"""The live view in the browser (``lasersurf serve``): Rig, Adjust, Scan and Sessions pages.

The web layer wires the stage packages as the command line does (no second implementation of
scanning, detection or fitting): :mod:`~lasersurf.web.rig` holds the devices,
:mod:`~lasersurf.web.service` the actions, :mod:`~lasersurf.web.app` the routes,
:mod:`~lasersurf.web.security` who may use them, :mod:`~lasersurf.web.server` runs it.
"""
