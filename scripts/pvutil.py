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


def white_view(width, height):
    """A render view of the given size, white background, no orientation axes."""
    from paraview.simple import CreateView

    view = CreateView("RenderView")
    view.ViewSize = [width, height]
    view.OrientationAxesVisibility = 0
    view.Background = [1, 1, 1]
    try:
        view.UseColorPaletteForBackground = 0
    except AttributeError:
        pass
    return view
