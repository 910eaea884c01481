# Shared by the ParaView scripts (pv_verify.py, previews.py); imported from pvpython.


def drawn_pixels(png):
    """Pixels of a rendered PNG that differ from its corner (background) pixel."""
    from vtkmodules.vtkIOImage import vtkPNGReader
    from vtkmodules.util.numpy_support import vtk_to_numpy

    r = vtkPNGReader()
    r.SetFileName(png)
    r.Update()
    rgb = vtk_to_numpy(r.GetOutput().GetPointData().GetScalars())
    return int((rgb != rgb[0]).any(axis=1).sum())
