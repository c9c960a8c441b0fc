import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantValueSource, ConstantVectorSource

from drake_us.registration.system import RegistrationSystem
from synthetic_arm import MakeSyntheticCase


def _Build(cloud, joints, request):
    source, path, _, _ = MakeSyntheticCase(150.0, seed=5, num_target=6000, num_source=10000)
    b = DiagramBuilder()
    reg = b.AddSystem(RegistrationSystem(source, path))
    c = b.AddSystem(ConstantValueSource(AbstractValue.Make(cloud)))
    j = b.AddSystem(ConstantValueSource(AbstractValue.Make(joints)))
    r = b.AddSystem(ConstantVectorSource([request]))
    b.Connect(c.get_output_port(), reg.GetInputPort("target_cloud"))
    b.Connect(j.get_output_port(), reg.GetInputPort("target_joints"))
    b.Connect(r.get_output_port(), reg.GetInputPort("request"))
    return b.Build(), reg, path


def test_registers_once_per_request_into_state():
    _, _, target, _ = MakeSyntheticCase(150.0, seed=5, num_target=6000, num_source=10000)
    diagram, reg, path = _Build(target.points, target.joints, 1.0)
    sim = Simulator(diagram)
    ctx = reg.GetMyContextFromRoot(sim.get_mutable_context())
    # Before any step nothing has been computed; output callbacks never register.
    assert reg.GetOutputPort("probe_path_array").Eval(ctx).shape == (0, 7)
    sim.AdvanceTo(0.01)
    ctx = reg.GetMyContextFromRoot(sim.get_mutable_context())
    arr = reg.GetOutputPort("probe_path_array").Eval(ctx)
    assert arr.shape == (len(path), 7)
    assert reg.GetOutputPort("converged").Eval(ctx)[0] == 1.0
    poses = reg.GetOutputPort("probe_path").Eval(ctx)
    assert len(poses) == len(path)
    state = ctx.get_abstract_state(0).get_value()
    assert state.request == 1.0
    # Further steps with the same request do not recompute (the held object stays the same).
    sim.AdvanceTo(0.05)
    ctx = reg.GetMyContextFromRoot(sim.get_mutable_context())
    assert ctx.get_abstract_state(0).get_value() is state


def test_bad_cloud_gives_empty_path_not_a_crash():
    diagram, reg, _ = _Build(np.full((50, 3), np.nan), {"shoulder": [0, 0, 0]}, 2.0)
    sim = Simulator(diagram)
    sim.AdvanceTo(0.01)
    ctx = reg.GetMyContextFromRoot(sim.get_mutable_context())
    assert reg.GetOutputPort("probe_path_array").Eval(ctx).shape == (0, 7)
    assert reg.GetOutputPort("converged").Eval(ctx)[0] == 0.0
    assert "no finite points" in ctx.get_abstract_state(0).get_value().message
