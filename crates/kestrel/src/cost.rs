//! The kernels of a cost declared in the model source ([`CostDef`]).
//!
//! A linear least-squares residual needs none (its matrices are in the
//! [`crate::ocp::Ocp`]); a nonlinear residual has its value with Jacobians
//! and the Hessian of `vᵀ y`; a general cost its value, gradient and
//! Hessian. Every method checks its inputs, writes into caller-owned buffers
//! (no allocation) and reports non-finite outputs as errors.

use nalgebra::{DMatrix, DVector, SVector};

use crate::casadi::CasadiFunction;
use crate::error::{ModelError, ensure_finite};
use crate::model::{CostDef, CostKind, check_output};

/// Values of a residual at one point: `y` and its Jacobians (column-major).
#[derive(Debug, Clone, PartialEq)]
pub struct ResidualValues {
    /// `y`.
    pub y: DVector<f64>,
    /// `dy/dx`.
    pub dydx: DMatrix<f64>,
    /// `dy/du` (empty for a terminal residual).
    pub dydu: DMatrix<f64>,
}

impl ResidualValues {
    /// Zeros for `ny` outputs over `nx` states and `nu` inputs.
    #[must_use]
    pub fn new(ny: usize, nx: usize, nu: usize) -> Self {
        Self { y: DVector::zeros(ny), dydx: DMatrix::zeros(ny, nx), dydu: DMatrix::zeros(ny, nu) }
    }
}

/// Value, gradient and Hessian of a general cost at one point; the Hessian
/// is over `(x, u)` (states first), or over `x` for a terminal term.
#[derive(Debug, Clone, PartialEq)]
pub struct CostValues<const NX: usize, const NU: usize> {
    /// `l`.
    pub value: f64,
    /// `dl/dx`.
    pub dldx: SVector<f64, NX>,
    /// `dl/du` (zero for a terminal term).
    pub dldu: SVector<f64, NU>,
    /// `∇²l`.
    pub hess: DMatrix<f64>,
}

/// The compiled kernels of one declared cost over a model with `NX`
/// states, `NU` inputs and `NP` parameters.
#[derive(Debug)]
pub struct CostKernels<const NX: usize, const NU: usize, const NP: usize> {
    def: &'static CostDef,
    stage: Option<CasadiFunction>,
    stage_hessian: Option<CasadiFunction>,
    terminal: Option<CasadiFunction>,
    terminal_hessian: Option<CasadiFunction>,
}

fn check<const NX: usize, const NU: usize, const NP: usize>(
    x: &SVector<f64, NX>,
    u: Option<&SVector<f64, NU>>,
    p: &SVector<f64, NP>,
) -> Result<(), ModelError> {
    ensure_finite("x", x.as_slice())?;
    if let Some(u) = u {
        ensure_finite("u", u.as_slice())?;
    }
    ensure_finite("p", p.as_slice())
}

fn missing(def: &CostDef, what: &str) -> ModelError {
    ModelError::Manifest { function: def.name, detail: format!("cost `{}` has no {what} kernel", def.name) }
}

fn sized(function: &CasadiFunction, buffer: &str, got: (usize, usize), want: (usize, usize)) -> Result<(), ModelError> {
    if got == want {
        Ok(())
    } else {
        Err(ModelError::Manifest {
            function: function.symbol(),
            detail: format!("`{buffer}` is {got:?}, the kernel writes {want:?}"),
        })
    }
}

impl<const NX: usize, const NU: usize, const NP: usize> CostKernels<NX, NU, NP> {
    /// Loads the kernels of `def` and checks their ports against the
    /// dimensions.
    ///
    /// # Errors
    /// [`ModelError::Manifest`] when a kernel does not match.
    pub fn new(def: &'static CostDef) -> Result<Self, ModelError> {
        let load = |f: &Option<crate::casadi::FunctionDef>| f.as_ref().map(CasadiFunction::new).transpose();
        let kernels = Self {
            def,
            stage: load(&def.stage)?,
            stage_hessian: load(&def.stage_hessian)?,
            terminal: load(&def.terminal_kernel)?,
            terminal_hessian: load(&def.terminal_hessian)?,
        };
        let (nw, ny, ny_e) = (NX + NU, def.ny, def.ny_e);
        let expect = |f: &Option<CasadiFunction>, ins: &[usize], outs: &[usize], needed: bool| {
            let Some(f) = f else {
                return if needed { Err(missing(def, "required")) } else { Ok(()) };
            };
            let d = f.definition();
            let got_in: Vec<usize> = d.inputs().iter().map(|p| p.len()).collect();
            let got_out: Vec<usize> = d.outputs().iter().map(|p| p.len()).collect();
            if got_in == ins && got_out == outs {
                Ok(())
            } else {
                Err(ModelError::Manifest {
                    function: f.symbol(),
                    detail: format!(
                        "port sizes {got_in:?} -> {got_out:?}, cost `{}` needs {ins:?} -> {outs:?}",
                        def.name
                    ),
                })
            }
        };
        match def.kind {
            CostKind::General => {
                expect(&kernels.stage, &[NX, NU, NP], &[1, NX, NU, nw * nw], true)?;
                expect(&kernels.terminal, &[NX, NP], &[1, NX, NX * NX], def.terminal)?;
            }
            CostKind::LeastSquares => {
                let nonlinear = !def.stage_is_linear();
                expect(&kernels.stage, &[NX, NU, NP], &[ny, ny * NX, ny * NU], nonlinear)?;
                expect(&kernels.stage_hessian, &[NX, NU, NP, ny], &[nw * nw], nonlinear)?;
                let nonlinear_e = !def.terminal_is_linear();
                expect(&kernels.terminal, &[NX, NP], &[ny_e, ny_e * NX], nonlinear_e)?;
                expect(&kernels.terminal_hessian, &[NX, NP, ny_e], &[NX * NX], nonlinear_e)?;
                let matrix = |m: Option<&[f64]>, len: usize| m.is_none_or(|m| m.len() == len);
                if !(matrix(def.vx, ny * NX) && matrix(def.vu, ny * NU) && matrix(def.vx_e, ny_e * NX)) {
                    return Err(ModelError::Manifest {
                        function: def.name,
                        detail: "a residual matrix does not match the dimensions".into(),
                    });
                }
            }
        }
        Ok(kernels)
    }

    /// The declaration.
    #[must_use]
    pub fn def(&self) -> &'static CostDef {
        self.def
    }

    /// The stage residual `y(x, u, p)` with its Jacobians.
    ///
    /// # Errors
    /// A linear or general cost (no residual kernel), buffers of other sizes,
    /// non-finite inputs or outputs, or a CasADi failure.
    pub fn residual_into(
        &mut self,
        x: &SVector<f64, NX>,
        u: &SVector<f64, NU>,
        p: &SVector<f64, NP>,
        out: &mut ResidualValues,
    ) -> Result<(), ModelError> {
        check(x, Some(u), p)?;
        let def = self.def;
        let f = self
            .stage
            .as_mut()
            .filter(|_| def.kind == CostKind::LeastSquares)
            .ok_or_else(|| missing(def, "residual"))?;
        sized(f, "dydx", out.dydx.shape(), (def.ny, NX))?;
        sized(f, "dydu", out.dydu.shape(), (def.ny, NU))?;
        sized(f, "y", out.y.shape(), (def.ny, 1))?;
        f.eval(
            &[x.as_slice(), u.as_slice(), p.as_slice()],
            &mut [out.y.as_mut_slice(), out.dydx.as_mut_slice(), out.dydu.as_mut_slice()],
        )?;
        (0..3).try_for_each(|port| {
            let values = [out.y.as_slice(), out.dydx.as_slice(), out.dydu.as_slice()][port];
            check_output(f, port, values)
        })
    }

    /// `∇²_(x,u) vᵀ y(x, u, p)` of the stage residual into `out` (`(NX+NU)²`).
    ///
    /// # Errors
    /// As [`CostKernels::residual_into`].
    pub fn residual_hessian_into(
        &mut self,
        x: &SVector<f64, NX>,
        u: &SVector<f64, NU>,
        p: &SVector<f64, NP>,
        v: &DVector<f64>,
        out: &mut DMatrix<f64>,
    ) -> Result<(), ModelError> {
        check(x, Some(u), p)?;
        ensure_finite("v", v.as_slice())?;
        let def = self.def;
        let f = self.stage_hessian.as_mut().ok_or_else(|| missing(def, "residual Hessian"))?;
        sized(f, "v", v.shape(), (def.ny, 1))?;
        sized(f, "hess", out.shape(), (NX + NU, NX + NU))?;
        f.eval(&[x.as_slice(), u.as_slice(), p.as_slice(), v.as_slice()], &mut [out.as_mut_slice()])?;
        check_output(f, 0, out.as_slice())
    }

    /// The terminal residual `y_e(x, p)` with its Jacobian (`out.dydu` is
    /// not touched).
    ///
    /// # Errors
    /// As [`CostKernels::residual_into`].
    pub fn terminal_residual_into(
        &mut self,
        x: &SVector<f64, NX>,
        p: &SVector<f64, NP>,
        out: &mut ResidualValues,
    ) -> Result<(), ModelError> {
        check::<NX, NU, NP>(x, None, p)?;
        let def = self.def;
        let f = self
            .terminal
            .as_mut()
            .filter(|_| def.kind == CostKind::LeastSquares)
            .ok_or_else(|| missing(def, "terminal residual"))?;
        sized(f, "y", out.y.shape(), (def.ny_e, 1))?;
        sized(f, "dydx", out.dydx.shape(), (def.ny_e, NX))?;
        f.eval(&[x.as_slice(), p.as_slice()], &mut [out.y.as_mut_slice(), out.dydx.as_mut_slice()])?;
        check_output(f, 0, out.y.as_slice())?;
        check_output(f, 1, out.dydx.as_slice())
    }

    /// `∇²_x vᵀ y_e(x, p)` of the terminal residual into `out` (`NX²`).
    ///
    /// # Errors
    /// As [`CostKernels::residual_into`].
    pub fn terminal_residual_hessian_into(
        &mut self,
        x: &SVector<f64, NX>,
        p: &SVector<f64, NP>,
        v: &DVector<f64>,
        out: &mut DMatrix<f64>,
    ) -> Result<(), ModelError> {
        check::<NX, NU, NP>(x, None, p)?;
        ensure_finite("v", v.as_slice())?;
        let def = self.def;
        let f = self.terminal_hessian.as_mut().ok_or_else(|| missing(def, "terminal residual Hessian"))?;
        sized(f, "v", v.shape(), (def.ny_e, 1))?;
        sized(f, "hess", out.shape(), (NX, NX))?;
        f.eval(&[x.as_slice(), p.as_slice(), v.as_slice()], &mut [out.as_mut_slice()])?;
        check_output(f, 0, out.as_slice())
    }

    /// A general stage cost with its gradient and Hessian (`out.hess` `(NX+NU)²`).
    ///
    /// # Errors
    /// A least-squares cost, buffers of other sizes, non-finite inputs or
    /// outputs, or a CasADi failure.
    pub fn general_into(
        &mut self,
        x: &SVector<f64, NX>,
        u: &SVector<f64, NU>,
        p: &SVector<f64, NP>,
        out: &mut CostValues<NX, NU>,
    ) -> Result<(), ModelError> {
        check(x, Some(u), p)?;
        let def = self.def;
        let f = self.stage.as_mut().filter(|_| def.kind == CostKind::General).ok_or_else(|| missing(def, "general"))?;
        sized(f, "hess", out.hess.shape(), (NX + NU, NX + NU))?;
        let mut value = [0.0];
        f.eval(
            &[x.as_slice(), u.as_slice(), p.as_slice()],
            &mut [&mut value, out.dldx.as_mut_slice(), out.dldu.as_mut_slice(), out.hess.as_mut_slice()],
        )?;
        out.value = value[0];
        check_output(f, 0, &value)?;
        check_output(f, 1, out.dldx.as_slice())?;
        check_output(f, 2, out.dldu.as_slice())?;
        check_output(f, 3, out.hess.as_slice())
    }

    /// A general terminal cost with its gradient and Hessian (`out.hess`
    /// `NX²`; `out.dldu` is set to zero).
    ///
    /// # Errors
    /// As [`CostKernels::general_into`].
    pub fn general_terminal_into(
        &mut self,
        x: &SVector<f64, NX>,
        p: &SVector<f64, NP>,
        out: &mut CostValues<NX, NU>,
    ) -> Result<(), ModelError> {
        check::<NX, NU, NP>(x, None, p)?;
        let def = self.def;
        let f = self
            .terminal
            .as_mut()
            .filter(|_| def.kind == CostKind::General)
            .ok_or_else(|| missing(def, "general terminal"))?;
        sized(f, "hess", out.hess.shape(), (NX, NX))?;
        let mut value = [0.0];
        f.eval(&[x.as_slice(), p.as_slice()], &mut [&mut value, out.dldx.as_mut_slice(), out.hess.as_mut_slice()])?;
        out.value = value[0];
        out.dldu.fill(0.0);
        check_output(f, 0, &value)?;
        check_output(f, 1, out.dldx.as_slice())?;
        check_output(f, 2, out.hess.as_slice())
    }
}
