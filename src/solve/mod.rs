//! The one non-linear least-squares core of hmdkit: a thin wrapper over tiny-solver's sparse
//! Levenberg-Marquardt (automatic derivatives, robust losses), plus parameter standard
//! deviations from the Jacobian at the solution.

use std::collections::HashMap;

use anyhow::{Result, bail};
use nalgebra::{DMatrix, DVector};
use tiny_solver::Optimizer;
use tiny_solver::factors::FactorImpl;
use tiny_solver::loss_functions::HuberLoss;

pub use tiny_solver::factors::Factor;

/// A least-squares problem over named parameter vectors.
pub struct Problem {
    inner: tiny_solver::Problem,
    /// Current values of every parameter vector.
    pub values: HashMap<String, DVector<f64>>,
    fixed: HashMap<String, Vec<usize>>,
}

/// Summary of a solve.
#[derive(Debug, Clone)]
pub struct SolveReport {
    /// Half the sum of squared (robustified) residuals before and after.
    pub initial_cost: f64,
    /// The same after the solve.
    pub final_cost: f64,
}

impl Default for Problem {
    fn default() -> Self {
        Self::new()
    }
}

impl Problem {
    /// An empty problem.
    pub fn new() -> Self {
        Self {
            inner: tiny_solver::Problem::new(),
            values: HashMap::new(),
            fixed: HashMap::new(),
        }
    }

    /// Declare a parameter vector with its initial value.
    pub fn add_parameter(&mut self, name: &str, value: DVector<f64>) {
        self.values.insert(name.to_string(), value);
    }

    /// Add a residual block of `dim` residuals over the named parameters, optionally under a
    /// Huber loss of the given scale.
    pub fn add_residual(
        &mut self,
        dim: usize,
        params: &[&str],
        factor: Box<dyn FactorImpl + Send>,
        huber: Option<f64>,
    ) {
        let loss = huber.map(|s| {
            Box::new(HuberLoss::new(s)) as Box<dyn tiny_solver::loss_functions::Loss + Send>
        });
        self.inner.add_residual_block(dim, params, factor, loss);
    }

    /// Hold one entry of a parameter vector at its current value.
    pub fn fix(&mut self, name: &str, index: usize) {
        self.inner.fix_variable(name, index);
        self.fixed.entry(name.to_string()).or_default().push(index);
    }

    /// Run Levenberg-Marquardt from the current values.
    pub fn solve(&mut self, max_iterations: usize) -> Result<SolveReport> {
        self.solve_to(max_iterations, 1e-10)
    }

    /// [`Problem::solve`], stopping once an iteration lowers the cost by less than
    /// `min_rel_decrease` of it: refits that start at a solution (a bootstrap's) need far less
    /// than a solve's full tolerance.
    pub fn solve_to(
        &mut self,
        max_iterations: usize,
        min_rel_decrease: f64,
    ) -> Result<SolveReport> {
        let blocks = self.inner.initialize_parameter_blocks(&self.values);
        let initial_cost = self.inner.compute_cost(&blocks);
        let opts = tiny_solver::OptimizerOptions {
            max_iteration: max_iterations,
            min_abs_error_decrease_threshold: 1e-12,
            min_rel_error_decrease_threshold: min_rel_decrease,
            min_error_threshold: 1e-20,
            ..Default::default()
        };
        let lm = tiny_solver::LevenbergMarquardtOptimizer::default();
        let Some(result) = lm.optimize(&self.inner, &self.values, Some(opts)) else {
            bail!("the least-squares solve diverged (non-finite cost)");
        };
        if result.values().any(|v| v.iter().any(|x| !x.is_finite())) {
            bail!("the least-squares solve produced non-finite parameters");
        }
        self.values = result;
        let blocks = self.inner.initialize_parameter_blocks(&self.values);
        Ok(SolveReport {
            initial_cost,
            final_cost: self.inner.compute_cost(&blocks),
        })
    }

    /// Raw residuals (no loss) at the current values, in the order the blocks were added.
    pub fn residuals(&self) -> Vec<f64> {
        let blocks = self.inner.initialize_parameter_blocks(&self.values);
        let r = self.inner.compute_residuals(&blocks, false);
        (0..r.nrows()).map(|i| r[(i, 0)]).collect()
    }

    /// Standard deviations of every free parameter, `σ² (JᵀJ)⁻¹` with `σ²` the residual
    /// variance per degree of freedom. Fixed entries get `None`.
    pub fn standard_deviations(&self) -> Result<HashMap<String, Vec<Option<f64>>>> {
        let blocks = self.inner.initialize_parameter_blocks(&self.values);
        let cols = self.inner.get_variable_name_to_col_idx_dict(&blocks);
        let n: usize = blocks
            .iter()
            .filter(|(k, _)| cols.contains_key(*k))
            .map(|(_, b)| b.tangent_size() - b.fixed_variables.len())
            .sum();
        let sym = self.inner.build_symbolic_structure(&blocks, n, &cols);
        let (res, jac) = self
            .inner
            .compute_residual_and_jacobian(&blocks, &cols, &sym);
        let m = res.nrows();
        if m <= n {
            bail!("{m} residuals cannot determine {n} parameters");
        }
        let mut jtj = DMatrix::<f64>::zeros(n, n);
        let dense = jac.to_dense();
        for r in 0..m {
            let nz: Vec<(usize, f64)> = (0..n)
                .filter_map(|c| {
                    let v = dense[(r, c)];
                    (v != 0.0).then_some((c, v))
                })
                .collect();
            for &(a, va) in &nz {
                for &(b, vb) in &nz {
                    jtj[(a, b)] += va * vb;
                }
            }
        }
        let ssr: f64 = (0..m).map(|i| res[(i, 0)] * res[(i, 0)]).sum();
        let sigma2 = ssr / (m - n) as f64;
        // Equilibrate before inverting: the columns mix pixels, metres and radians.
        let d: Vec<f64> = (0..n).map(|i| jtj[(i, i)].sqrt().max(1e-300)).collect();
        let scaled = DMatrix::from_fn(n, n, |i, j| jtj[(i, j)] / (d[i] * d[j]));
        let Some(chol) = scaled.clone().cholesky() else {
            if log::log_enabled!(log::Level::Debug) {
                let ev = scaled.symmetric_eigen();
                let mut e: Vec<(f64, usize)> = ev.eigenvalues.iter().copied().zip(0..).collect();
                e.sort_by(|a, b| a.0.total_cmp(&b.0));
                for (v, k) in e.iter().take(3) {
                    let col = ev.eigenvectors.column(*k);
                    let (imax, _) = col.iamax_full();
                    log::debug!(
                        "eigen {v:e} largest component at column {imax:?} of {n}; cols {cols:?}"
                    );
                }
            }
            bail!("the problem is degenerate: some parameters are not determined by the data");
        };
        let inv = chol.inverse();
        let cov = DMatrix::from_fn(n, n, |i, j| inv[(i, j)] / (d[i] * d[j]));
        let mut out = HashMap::new();
        for (name, v) in &self.values {
            let fixed = self.fixed.get(name).cloned().unwrap_or_default();
            let Some(&start) = cols.get(name) else {
                out.insert(name.clone(), vec![None; v.len()]);
                continue;
            };
            let mut col = start;
            let sd = (0..v.len())
                .map(|i| {
                    if fixed.contains(&i) {
                        None
                    } else {
                        let s = (sigma2 * cov[(col, col)]).sqrt();
                        col += 1;
                        Some(s)
                    }
                })
                .collect();
            out.insert(name.clone(), sd);
        }
        Ok(out)
    }
}
