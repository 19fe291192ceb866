"""The demonstrator's physics: pure functions of state, inputs and parameters (paper sections 3-4).

  physics.py     derivatives(x, u, p, dx), the fixed-step integrator and the named states and inputs
  hydraulics.py  orifice and servovalve metering-edge flows
  params.py      the rig configuration turned into the flat parameter array the compiled model reads
  derivation.py  parameters the paper over-determines, derived each way it allows

Used alike by the simulated rig (sim_backend: clocks, noise, quantisation and faults wrap it from
outside) and by the loop design tool (rig.control.design, which linearises the same derivatives).
"""
