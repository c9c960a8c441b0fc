"""The patient SDF loads in Drake 1.51 with two links and compliant hydroelastic tissue."""

import numpy as np
import pytest
from pydrake.geometry import (AddRigidHydroelasticProperties, HydroelasticContactRepresentation, ProximityProperties,
                              Role, Sphere)
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph, ContactModel
from pydrake.multibody.tree import SpatialInertia
from pydrake.systems.framework import DiagramBuilder

from drake_us.atlas.anatomy import ArmModel
from drake_us.errors import DrakeUsError


@pytest.mark.parametrize("elbow_deg", [100.0, 160.0])
def test_patient_sdf_loads_with_compliant_contact(tmp_path, elbow_deg):
    model = ArmModel("V3", elbow_deg)
    sdf = model.WriteDrakeModel(tmp_path / "patient")
    assert sdf.name == "patient.sdf"
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, time_step=1e-3)
    plant.set_contact_model(ContactModel.kHydroelastic)
    (patient,) = Parser(plant).AddModels(str(sdf))
    upper = plant.GetBodyByName("upperarm", patient)
    fore = plant.GetBodyByName("forearm", patient)
    plant.WeldFrames(plant.world_frame(), upper.body_frame())
    # A rigid ball pressed 3 mm into the skin above mid forearm.
    ball_instance = plant.AddModelInstance("ball")
    ball = plant.AddRigidBody("ball", ball_instance, SpatialInertia.SolidSphereWithMass(0.1, 0.01))
    props = ProximityProperties()
    AddRigidHydroelasticProperties(0.01, props)
    plant.RegisterCollisionGeometry(ball, RigidTransform(), Sphere(0.01), "ball", props)
    plant.Finalize()
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    plant_context = plant.GetMyContextFromRoot(context)
    lm = model.landmarks_A
    sigma = model.l_u + 0.5 * model.l_f
    _, b = model.CrossSection(np.array([sigma]))
    top = model.FromTube(np.array([sigma]), [0.0], [b[0]])[0]
    plant.SetFreeBodyPose(plant_context, ball, RigidTransform(top + [0.0, 0.0, 0.007]))
    query = plant.get_geometry_query_input_port().Eval(plant_context)
    surfaces = query.ComputeContactSurfaces(HydroelasticContactRepresentation.kTriangle)
    assert len(surfaces) == 1
    assert 2e-5 < surfaces[0].total_area() < 3e-4
    inspector = query.inspector()
    fore_ids = plant.GetCollisionGeometriesForBody(fore)
    assert {surfaces[0].id_M(), surfaces[0].id_N()} & set(fore_ids)
    (upper_id,) = plant.GetCollisionGeometriesForBody(upper)
    assert inspector.CollisionFiltered(upper_id, fore_ids[0])
    # Separate skin-coloured visuals per link, so a label image tells the segments apart.
    for body in (upper, fore):
        (visual,) = inspector.GetGeometries(plant.GetBodyFrameIdOrThrow(body.index()), Role.kIllustration)
        assert inspector.GetName(visual).endswith("_visual")
    # Model frame = A: the link frames coincide with the model frame.
    X_WA = plant.GetFrameByName("__model__", patient).CalcPoseInWorld(plant_context)
    assert np.allclose(X_WA.GetAsMatrix4(), np.eye(4))
    assert plant.CalcTotalMass(plant_context, [patient]) == pytest.approx(2.5, rel=0.5)
    assert np.isfinite(lm["wrist"]).all()


def test_unwritable_folder_is_refused(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(DrakeUsError):
        ArmModel("V1", 150.0).WriteDrakeModel(blocker / "sub")


def test_visual_meshes_have_outward_vertex_normals(tmp_path):
    ArmModel("V1", 130.0).WriteDrakeModel(tmp_path)
    for name in ("upperarm", "forearm"):
        lines = (tmp_path / f"{name}.obj").read_text().splitlines()
        V = np.array([[float(x) for x in l.split()[1:]] for l in lines if l.startswith("v ")])
        N = np.array([[float(x) for x in l.split()[1:]] for l in lines if l.startswith("vn ")])
        F = np.array([[int(t.split("//")[0]) - 1 for t in l.split()[1:]] for l in lines if l.startswith("f ")])
        assert len(V) == len(N) and np.allclose(np.linalg.norm(N, axis=1), 1.0, atol=1e-5)
        face_n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
        agree = np.einsum("ij,ij->i", face_n, N[F].mean(axis=1)) > 0
        assert agree.mean() > 0.999


def test_probe_sized_indentation_gives_soft_tissue_forces(tmp_path):
    # A 10 x 40 mm rigid probe face pressed 4 mm into the forearm: a few newtons, as in scanning.
    from pydrake.geometry import Box
    from pydrake.math import RotationMatrix

    model = ArmModel("V1", 140.0)
    sdf = model.WriteDrakeModel(tmp_path)
    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlantSceneGraph(builder, time_step=0.0)
    plant.set_contact_model(ContactModel.kHydroelastic)
    (patient,) = Parser(plant).AddModels(str(sdf))
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("__model__", patient))
    probe = plant.AddRigidBody("probe", plant.AddModelInstance("probe"),
                               SpatialInertia.SolidBoxWithMass(0.2, 0.01, 0.04, 0.02))
    props = ProximityProperties()
    AddRigidHydroelasticProperties(0.005, props)
    plant.RegisterCollisionGeometry(probe, RigidTransform(), Box(0.01, 0.04, 0.02), "probe", props)
    plant.Finalize()
    diagram = builder.Build()
    plant_context = plant.GetMyContextFromRoot(diagram.CreateDefaultContext())
    sigma = model.l_u + 0.5 * model.l_f
    _, b = model.CrossSection(np.array([sigma]))
    top = model.FromTube(np.array([sigma]), [0.0], [b[0]])[0]
    axis = model.landmarks_A["wrist"] - model.landmarks_A["elbow"]
    R = RotationMatrix.MakeZRotation(np.arctan2(axis[1], axis[0]) - np.pi / 2)
    forces = []
    for depth in (2e-3, 4e-3):
        plant.SetFreeBodyPose(plant_context, probe, RigidTransform(R, top + [0.0, 0.0, 0.01 - depth]))
        results = plant.get_contact_results_output_port().Eval(plant_context)
        assert results.num_hydroelastic_contacts() == 1
        forces.append(abs(results.hydroelastic_contact_info(0).F_Ac_W().translational()[2]))
    assert 1.0 < forces[1] < 15.0
    assert forces[1] > 1.5 * forces[0]
