"""The FCM core: the box, cells, the Gaussian spreading kernels, the wall-bounded Stokes solver, the mobility (monopoles, stresslets, lubrication-coupled), its references and FFTW planning."""
