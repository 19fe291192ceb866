"""``rig tui``: the terminal UI for test engineers (textual).

  app.py       RigApp: bindings (emergency stop on space, from every screen), the UI-rate poll timer
  screens.py   monitor, limits and events, setup; the trip-acknowledge and file dialogs
  widgets.py   state banner, readouts, plots, limits table, event list, queue, loop health, messages
  plot.py      braille line plots of the last seconds of a channel, with y ticks and a time axis
  bridge.py    the only place that talks to the rig: a live supervisor thread, or a log being written
  terminal.py  textual's Linux driver made safe for a process that runs the control loop (hang-ups)
  shutdown.py  stop signals on a thread of their own; the watchdog that ends a hung exit, rig safe first
  feed.py      stream items into readouts, plot windows, events and loop-health figures (pure)
  queue.py     the procedure or campaign queue: loaded and checked as 'rig check' does
  view.py      the snapshot the screens draw
  rig.tcss     all layout and colours (fits 80 x 24)

docs/tui.md describes the keys, the screens and how it is built.
"""
