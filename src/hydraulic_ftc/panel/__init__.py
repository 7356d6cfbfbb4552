"""The operator panel (thesis app. E.1.1): a browser client of the runtime's command interface.

``hftc rig serve`` (:mod:`hydraulic_ftc.panel.serve`) starts the virtual bench (a child
process), the runtime (:class:`hydraulic_ftc.rig.commands.Runtime`) and one web server that
carries both the runtime's JSON API (:func:`hydraulic_ftc.rig.server.make_app`) and the
panel, mounted under ``/panel`` (:mod:`hydraulic_ftc.panel.api`): static HTML/JS
(``panel/static``; plotly.js from the installed ``plotly`` package) and the few endpoints the
runtime's API does not have (control lease, fault injection, gains editing, CSV upload,
recordings, loop-timing histogram, event log, a monitor stream with all seven estimates and
their true values). No control logic lives in the browser: every button is one request.
"""
