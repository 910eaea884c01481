#!/usr/bin/env pvpython
"""Writes one small particle cloud with ParaView's / VTK's own writers in every setting a user
can pick, for the import tests (tests/integration_tests/test_paraview.rs):

  p_m{mode}_c{comp}_e{enc}_h{bits}.vtp  vtkXMLPolyDataWriter: data mode 0 ascii, 1 binary,
                                        2 appended; compressor 0 none, 1 zlib, 2 LZ4; appended
                                        data 0 raw, 1 base64; header UInt32 / UInt64
  u.vtu                                 vtkXMLUnstructuredGridWriter (vertex cells)
  sd_default.vtp, sd_default.vtu        paraview.simple.SaveData with its defaults
  sd_legacy_binary.vtk, sd_legacy_ascii.vtk   SaveData(..., FileType=...) (VTK 5.1, METADATA)
  series.pvd (+ series/)                SaveData of a three-step series, WriteTimeSteps=1
  w_{ascii,zlib,lz4}.vti                a Wavelet image: ascii, binary zlib, appended raw LZ4

Point k of the N = 50: position (0.01 k, 0.02 (k mod 7), 0.5 + 0.001 k²), velocity (k, -k, k/2),
density 1000 + k (Float64), id 3k + 1 (vtkIdType); the series' step s moves x by 0.1 s.

usage: pvpython scripts/pv_writer_variants.py OUT_DIR
"""
import os
import sys

from paraview.simple import SaveData, TrivialProducer, MergeBlocks, Wavelet, XMLPolyDataReader
from vtkmodules.vtkCommonCore import vtkPoints, vtkFloatArray, vtkDoubleArray, vtkIdTypeArray
from vtkmodules.vtkCommonDataModel import vtkPolyData, vtkCellArray, vtkUnstructuredGrid, VTK_VERTEX
from vtkmodules.vtkIOXML import vtkXMLPolyDataWriter, vtkXMLUnstructuredGridWriter, vtkXMLImageDataWriter

out = sys.argv[1]
os.makedirs(out, exist_ok=True)
N = 50


def cloud(shift=0.0):
    pts = vtkPoints()
    pts.SetDataTypeToFloat()
    vel = vtkFloatArray()
    vel.SetName("velocity")
    vel.SetNumberOfComponents(3)
    rho = vtkDoubleArray()
    rho.SetName("density")
    ids = vtkIdTypeArray()
    ids.SetName("id")
    verts = vtkCellArray()
    for k in range(N):
        pts.InsertNextPoint(0.01 * k + shift, 0.02 * (k % 7), 0.5 + 0.001 * k * k)
        vel.InsertNextTuple3(k, -k, 0.5 * k)
        rho.InsertNextValue(1000.0 + k)
        ids.InsertNextValue(3 * k + 1)
        verts.InsertNextCell(1)
        verts.InsertCellPoint(k)
    pd = vtkPolyData()
    pd.SetPoints(pts)
    pd.SetVerts(verts)
    for a in (vel, rho, ids):
        pd.GetPointData().AddArray(a)
    return pd, pts, verts, (vel, rho, ids)


pd, pts, verts, arrays = cloud()
for mode in (0, 1, 2):
    for comp in (0, 1, 2):
        for enc in (0, 1):
            if mode != 2 and enc == 1:
                continue
            for bits in (32, 64):
                w = vtkXMLPolyDataWriter()
                w.SetInputData(pd)
                w.SetFileName(os.path.join(out, f"p_m{mode}_c{comp}_e{enc}_h{bits}.vtp"))
                w.SetDataMode(mode)
                w.SetCompressorType(comp)
                w.SetEncodeAppendedData(enc)
                w.SetHeaderTypeToUInt32() if bits == 32 else w.SetHeaderTypeToUInt64()
                assert w.Write() == 1

ug = vtkUnstructuredGrid()
ug.SetPoints(pts)
ug.SetCells(VTK_VERTEX, verts)
for a in arrays:
    ug.GetPointData().AddArray(a)
w = vtkXMLUnstructuredGridWriter()
w.SetInputData(ug)
w.SetFileName(os.path.join(out, "u.vtu"))
assert w.Write() == 1

src = TrivialProducer()
src.GetClientSideObject().SetOutput(pd)
SaveData(os.path.join(out, "sd_default.vtp"), proxy=src)
SaveData(os.path.join(out, "sd_default.vtu"), proxy=MergeBlocks(Input=src))
SaveData(os.path.join(out, "sd_legacy_binary.vtk"), proxy=src, FileType="Binary")
SaveData(os.path.join(out, "sd_legacy_ascii.vtk"), proxy=src, FileType="Ascii")

steps = []
for s in range(3):
    w = vtkXMLPolyDataWriter()
    w.SetInputData(cloud(0.1 * s)[0])
    steps.append(os.path.join(out, f"step_{s}.vtp"))
    w.SetFileName(steps[-1])
    assert w.Write() == 1
SaveData(os.path.join(out, "series.pvd"), proxy=XMLPolyDataReader(FileName=steps), WriteTimeSteps=1)

wav = Wavelet(WholeExtent=[0, 6, 0, 4, 0, 3])
wav.UpdatePipeline()
image = wav.GetClientSideObject().GetOutput()
for name, mode, comp in (("ascii", 0, 0), ("zlib", 1, 1), ("lz4", 2, 2)):
    w = vtkXMLImageDataWriter()
    w.SetInputData(image)
    w.SetFileName(os.path.join(out, f"w_{name}.vti"))
    w.SetDataMode(mode)
    w.SetCompressorType(comp)
    assert w.Write() == 1
