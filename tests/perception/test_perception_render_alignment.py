"""The simulated camera's intrinsics describe the images Drake's VTK renderer draws.

A sphere at a known place in front of the camera, rendered as a depth image and back-projected
with ``RenderedIntrinsics``, must give back its centre to a small fraction of a pixel, for any
image size and principal point: otherwise every simulated cloud, keypoint and registered path
is shifted sideways. The declared CameraInfo values alone are half a pixel off with this Drake;
when a Drake release draws as documented, the second assertion fails and the offset goes.
"""

import numpy as np
import pytest
from scipy.optimize import least_squares

from drake_us.perception.extraction import BackProject
from drake_us.perception.simulation import RENDERED_PRINCIPAL_POINT_OFFSET_PX, RenderedIntrinsics


def _RenderSphereDepth(width, height, f_px, cx, cy, p_CS, radius_m):
    from pydrake.geometry import (ClippingRange, DepthRange, DepthRenderCamera, GeometryInstance,
                                  MakeRenderEngineVtk, PerceptionProperties, RenderCameraCore,
                                  RenderEngineVtkParams, RenderLabel, SceneGraph, Sphere)
    from pydrake.math import RigidTransform
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.sensors import CameraInfo

    builder = DiagramBuilder()
    scene_graph = builder.AddSystem(SceneGraph())
    scene_graph.AddRenderer("vtk", MakeRenderEngineVtk(RenderEngineVtkParams()))
    source = scene_graph.RegisterSource("test")
    sphere = GeometryInstance(RigidTransform(p_CS), Sphere(radius_m), "sphere")
    props = PerceptionProperties()
    props.AddProperty("label", "id", RenderLabel(3))
    sphere.set_perception_properties(props)
    scene_graph.RegisterAnchoredGeometry(source, sphere)
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    info = CameraInfo(width, height, f_px, f_px, cx, cy)
    # The camera frame C at the world origin, looking along +z.
    camera = DepthRenderCamera(RenderCameraCore("vtk", info, ClippingRange(0.1, 5.0),
                                                RigidTransform()), DepthRange(0.1, 4.0))
    query = scene_graph.get_query_output_port().Eval(scene_graph.GetMyContextFromRoot(context))
    image = query.RenderDepthImage(camera, scene_graph.world_frame_id(), RigidTransform())
    depth = np.array(image.data, dtype=float)[..., 0]
    depth[~(np.isfinite(depth) & (depth < 3.0))] = np.nan
    return depth


def _SphereCentre(p, radius_m, guess):
    return least_squares(lambda c: np.linalg.norm(p - c, axis=1) - radius_m, guess).x


@pytest.mark.parametrize("width,height,f_px,cx,cy", [
    (640, 576, 504.0, 320.0, 288.0),  # the station's Kinect-like camera
    (320, 240, 290.0, 159.5, 119.5),
    (641, 481, 580.0, 300.0, 250.0),
])
def test_rendered_intrinsics_back_project_a_sphere_onto_its_centre(width, height, f_px, cx, cy):
    p_CS, radius = np.array([0.013, -0.021, 0.8]), 0.05
    depth = _RenderSphereDepth(width, height, f_px, cx, cy, p_CS, radius)
    m_per_px = p_CS[2] / f_px

    K = RenderedIntrinsics(width, height, f_px, f_px, cx, cy)
    p = BackProject(depth, K).reshape(-1, 3)
    p = p[np.all(np.isfinite(p), axis=1)]
    assert len(p) > 1000
    err_px = (_SphereCentre(p, radius, p_CS + 0.01) - p_CS)[:2] / m_per_px
    assert np.all(np.abs(err_px) < 0.1), err_px

    # The declared values alone: the renderer's own offset shows.
    declared = RenderedIntrinsics(width, height, f_px, f_px, cx - RENDERED_PRINCIPAL_POINT_OFFSET_PX,
                                  cy - RENDERED_PRINCIPAL_POINT_OFFSET_PX)
    p = BackProject(depth, declared).reshape(-1, 3)
    p = p[np.all(np.isfinite(p), axis=1)]
    err_px = (_SphereCentre(p, radius, p_CS + 0.01) - p_CS)[:2] / m_per_px
    assert np.all(np.abs(err_px) > 0.3), err_px
