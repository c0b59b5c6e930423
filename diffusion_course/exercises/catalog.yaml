# The exercises in course order (section numbers of the course notes).
# Step k of exercise E is the library region "### BEGIN SOLUTION E.k"; the
# module holding it is found from the regions. A new section adds an entry here
# and regions in its code.
exercises:
  - id: brownian
    title: Brownian motion and Euler-Maruyama
    section: "2.1.1 Brownian motion"
    summary: >
      Simulate dx = f(x, t) dt + g dW one small step at a time, then see
      Brownian motion as the driftless case and the Ornstein-Uhlenbeck process
      reach its stationary N(0, sigma^2 / (2 theta)).
    steps:
      - title: one Euler-Maruyama step
        reading: "course Eq. (5), the Euler-Maruyama discretisation of Eq. (1)"
        equation: "x_{k+1} = x_k + f(x_k, t_k) dt + g sqrt(dt) xi_k,  xi_k ~ N(0, I)"
        hint: >
          A Brownian increment over dt has variance dt, so its standard
          deviation is sqrt(dt), not dt. The drift is multiplied by dt.
      - title: Brownian motion through euler_maruyama
        reading: "course Sec. 2.1.1: Eq. (1) with zero drift"
        equation: "W(t_{k+1}) = W(t_k) + sqrt(t_{k+1} - t_k) xi_k"
        hint: >
          Brownian motion is dx = 0 dt + scale dW: call euler_maruyama with a drift
          returning zeros and diffusion `scale`, passing generator and noise on.
  - id: mc
    title: Monte Carlo integration and importance sampling
    section: "2.2 Monte Carlo integration"
    summary: >
      The sample mean and its standard error std / sqrt(N) (the N^-1/2 rate in
      any dimension), importance sampling with weights p / q, and the
      self-normalised estimator for a target known up to a constant.
    steps:
      - title: the Monte Carlo estimate and its standard error
        reading: "course Sec. 2.2, Eq. (8) with p uniform"
        equation: "I_N = (1/N) sum f(x_i),  stderr = std(f) / sqrt(N)"
        hint: >
          Mean and standard deviation over dimension 0 (the draws); the error of
          the mean falls as 1/sqrt(N), not 1/N.
      - title: importance weights
        reading: "course Eq. (8): f / p with samples drawn from p"
        equation: "I_N = (1/N) sum f(x_i) p(x_i) / q(x_i),  x_i ~ q"
        hint: >
          w = exp(log p - log q): the target over the proposal. Reshape w so it
          broadcasts over f's trailing dimensions.
      - title: self-normalised importance sampling
        reading: "course Sec. 2.2, importance sampling when p is known up to a constant"
        equation: "I_N = sum w_i f(x_i) / sum w_i"
        hint: >
          torch.softmax(log_w, dim=0) gives w_i / sum w_i without overflow, even
          for log weights near 800; then sum (not average) over the draws.
  - id: mh
    title: Metropolis-Hastings with an asymmetric proposal
    section: "2.3.1 Metropolis-Hastings algorithm"
    summary: >
      The acceptance ratio a = p(x') q(x | x') / (p(x) q(x' | x)) in log space,
      and the accept test; an independence sampler stays exact only with the
      Hastings term.
    steps:
      - title: the log acceptance ratio with the Hastings term
        reading: "course Sec. 2.3.1 (its listing's ratio p(x*) / p(x_t), here with the Hastings term)"
        equation: "log a = log p(x') - log p(x) + log q(x | x') - log q(x' | x)"
        hint: >
          log_q_backward is log q(x | x') (proposing the old point from the new
          one) and enters with a plus sign; log_q_forward = log q(x' | x) with a
          minus sign. Leave them out when they are None (symmetric proposal).
      - title: the accept test and the acceptance probability
        reading: "course Sec. 2.3.1 (the accept step of its listing, in log space)"
        equation: "accept iff log u < log a;   alpha = min(1, exp(log a))"
        hint: >
          Compare log u with log a (not with a). The probability is capped at 1:
          clamp the log ratio at 0 before exponentiating.
  - id: langevin
    title: ULA and MALA
    section: "2.3.2 Langevin Monte Carlo sampling"
    summary: >
      The unadjusted Langevin step, its stationary variance 1/(1 - h/2) on
      N(0, 1), and the Metropolis correction that removes that bias.
    steps:
      - title: the Langevin update
        reading: "course Eqs. (4)-(5); Eq. (9) with tau^2 = 2h"
        equation: "x' = x + h grad log p(x) + sqrt(2h) xi"
        hint: >
          The noise scale is sqrt(2h), not sqrt(h) and not 2h; the drift is h
          times the score (no factor 1/2 in this convention).
      - title: the Langevin proposal's log-density
        reading: "course Sec. 2.3.2 (the proposal of Eq. (9) as a density)"
        equation: "log q(x' | x) = -|x' - x - h grad log p(x)|^2 / (4h) + const"
        hint: >
          The proposal is N(x + h s(x), 2h I): the squared residual is divided by
          2 * variance = 4h, and summed over the last dimension.
      - title: MALA's Metropolis-Hastings ratio
        reading: "course Sec. 2.3.2 (MALA: Eq. (9) plus the test of Sec. 2.3.1)"
        equation: "log a = log p(y) - log p(x) + log q(x | y) - log q(y | x)"
        hint: >
          langevin_log_density(x_to, x_from, score_from, h). The backward term
          proposes x from y with y's score s_y; the forward term y from x with x's
          score.
  - id: annealed
    title: Annealed Langevin
    section: "2.3.3 Annealed Langevin Monte Carlo sampling"
    summary: >
      Langevin steps along temperatures T (the target p^(1/T)) or noise levels
      sigma_i with step alpha_i = h sigma_i^2 / sigma_min^2 (Song and Ermon).
    steps:
      - title: the tempered Langevin step
        reading: "course Eq. (10)"
        equation: "x' = x + (tau^2 / 2T) grad log p(x) + tau xi"
        hint: >
          The score of p^(1/T) is grad log p / T. With h = tau^2 / 2 this is
          langevin_update: reuse it rather than writing the step again.
      - title: the step size of each noise level
        reading: "course Sec. 2.3.3 and Eq. (47) (Song and Ermon's step)"
        equation: "alpha_i = h sigma_i^2 / sigma_L^2   (sigma_L the smallest level)"
        hint: >
          The factor is (sigma_i / sigma_min)^2: squared, and relative to the
          smallest sigma, so the last level takes the base step h.
  - id: hmc
    title: Leapfrog and Hamiltonian Monte Carlo
    section: "2.3.4 Hamiltonian Monte Carlo sampling"
    summary: >
      The leapfrog integrator (half kicks at both ends), the momentum flip that
      makes the proposal an involution, and the Metropolis test on the energy
      H = -log p(x) + K(p).
    steps:
      - title: the leapfrog trajectory
        reading: "course Eqs. (6)-(7), discretised"
        equation: "p += (h/2) s(x);  L - 1 times: x += h M^-1 p, p += h s(x);  then x += h M^-1 p, p += (h/2) s(x)   (s = grad log p)"
        hint: >
          Start and end with a half kick (h/2); in between, merged full kicks.
          Full kicks at the ends are still accepted by the Metropolis test but lose
          second-order accuracy and reversibility.
      - title: the momentum flip
        reading: "course Sec. 2.3.4"
        equation: "(x, p) -> (x_L, -p_L)"
        hint: >
          Negate the final momentum, so that applying the map twice returns to
          the start.
      - title: the energy in the Metropolis test
        reading: "course Eq. (7): the Hamiltonian H = U + K"
        equation: "log a = [log p(x_L) - K(p_L)] - [log p(x_0) - K(p_0)]"
        hint: >
          Compare -H at the end with -H at the start: log p minus the kinetic
          energy K(p) = p^T M^-1 p / 2 on both sides (self.metric.kinetic).
  - id: pathtrace
    title: "Path tracing: cosine sampling, MIS, Russian roulette"
    section: "3.1 Path-space and 3.2 Multiple Importance Sampling"
    summary: >
      The pieces of the path tracer's estimator: directions with density
      cos(theta)/pi, the power heuristic that weights BSDF against light
      sampling, and Russian roulette that ends paths without bias.
    steps:
      - title: cosine-weighted hemisphere sampling
        reading: "course Sec. 3.1 (sampling the next path vertex)"
        equation: "r = sqrt(u0), phi = 2 pi u1, w = (r cos phi, r sin phi, sqrt(1 - u0));  p(w) = cos(theta) / pi"
        hint: >
          Malley's method: a uniform point on the unit disk has radius sqrt(u0),
          not u0; lift it to the hemisphere with z = sqrt(1 - r^2).
      - title: the power heuristic
        reading: "course Eq. (16) (the balance heuristic; the power heuristic squares each density)"
        equation: "w_a = p_a^2 / (p_a^2 + p_b^2)"
        hint: >
          Squares, not first powers; write it as 1 / (1 + (b/a)^2) so nothing
          overflows, and return 0 where p_a = 0.
      - title: Russian roulette
        reading: "course Sec. 3.3 (ending paths without bias)"
        equation: "q = min(max(beta) eta^2, 0.95);  survive iff u < q;  beta <- beta / q"
        hint: >
          The survivors' throughput is divided by q (the survival probability),
          not multiplied, and not by 1 - q: then E[estimate] is unchanged.
  - id: pssmlt
    title: "PSSMLT: Kelemen's mutation, expected-value splats, the normalisation b"
    section: "3.4 Metropolis Light Transport"
    summary: >
      Metropolis light transport in primary sample space: a chain on u in
      [0, 1)^D with stationary density c(u) / b, moved by Kelemen's small step,
      splatting both the state and the proposal weighted by the acceptance
      probability, and scaled by b, the mean path luminance from a bootstrap.
    steps:
      - title: "Kelemen's small step, wrapped to [0, 1)"
        reading: "course Sec. 3.4 (MLT's small perturbations, here of primary samples; Kelemen et al. 2002, Eq. 11)"
        equation: "u' = (u +/- s2 exp(-log(s2 / s1) xi)) mod 1,  xi ~ U(0, 1), sign +/- with probability 1/2"
        hint: >
          One uniform r in [0, 2) gives both: the sign from r < 1 and xi = r mod 1.
          The offsets run from s2 (xi = 0) down to s1 (xi = 1); wrap the result
          with wrap_unit, so the proposal is symmetric on the torus.
      - title: the expected-value splat weights
        reading: "course Sec. 3.4 (Metropolis-Hastings of Sec. 2.3.1 on Eq. (14); its acceptance probability a as a weight)"
        equation: "splat (1 - a) value(x) / c(x) at x and a value(y) / c(y) at y"
        hint: >
          The current state keeps weight 1 - a, the proposal gets a, each divided
          by its own luminance c; the proposal's weight is 0 where c(y) = 0
          (there a = 0 too). Then each step splats luminance exactly 1.
      - title: the normalisation b from the bootstrap
        reading: "course Eq. (14) (the chain samples c / b and knows c only: b = integral of c)"
        equation: "b = (1/N) sum_i c(u_i),  se = std(per-pass means) / sqrt(passes)  (i.i.d.: std(c) / sqrt(N))"
        hint: >
          Average the luminances of all N bootstrap paths, the zeros included.
          With 8 passes or more the error comes from the spread of the per-pass
          means (reshape to (passes, -1)); divide standard deviations by square roots.
  - id: sgld
    title: SGD and SGLD
    section: "4.3 Stochastic Gradient Langevin Dynamics (SGLD)"
    summary: >
      The minibatch loss that is unbiased for the full-data posterior (the N/n
      factor), and the SGLD step: half an SGD step of size eta plus noise of
      variance eta.
    steps:
      - title: the minibatch loss with the N/n factor
        reading: "course Sec. 4.4, Eqs. (22)-(23), with a minibatch"
        equation: "L~(theta) = -log p(theta) - (N / n) sum_{i in batch} log p(x_i | theta)"
        hint: >
          n is the batch size (the last dimension of log_likelihood); scale the
          batch sum by N / n, and do not scale the prior.
      - title: the SGLD step
        reading: "course Eq. (19)"
        equation: "theta' = theta - (eta / 2) grad L~(theta) + sqrt(eta) xi"
        hint: >
          This is langevin_update with score -grad and h = eta / 2: then the
          noise sqrt(2h) = sqrt(eta) comes out right by itself.
  - id: vae
    title: "VAE: reparameterisation and ELBO; HVAE: the per-level KL"
    section: "5.1.1-5.1.3 ELBO, VAEs and hierarchical VAEs"
    summary: >
      Draws of q(z | x) as differentiable functions of noise, the Gaussian KL
      in closed form, the ELBO, and the KL term of each level of a hierarchical VAE.
    steps:
      - title: the reparameterisation trick
        reading: "course Sec. 5.1.2"
        equation: "z = mu + exp(logvar / 2) eps,  eps ~ N(0, I)"
        hint: >
          The standard deviation is exp(logvar / 2), not exp(logvar) (that is
          the variance).
      - title: the Gaussian KL in closed form
        reading: "course Eq. (31), the prior-matching term"
        equation: "KL = 1/2 sum( logvar_p - logvar_q + (var_q + (mu_q - mu_p)^2) / var_p - 1 )"
        hint: >
          Check it against torch.distributions.kl_divergence on two Normals. The
          squared mean difference is divided by the prior's variance, and the -1
          is per dimension.
      - title: the ELBO
        reading: "course Eq. (31)"
        equation: "ELBO(x) = E_q[log p(x | z)] - KL(q(z | x) || p(z))"
        hint: >
          Average the reconstruction term over the draws (dimension 0), then
          subtract the KL, once.
      - title: the per-level KL of a hierarchical VAE
        reading: "course Sec. 5.1.3 (the HVAE's ELBO, level by level)"
        equation: "KL_t ~ log q(z_t | z_{t-1}) - log p(z_t | z_{t+1}),  z_t ~ q"
        hint: >
          The prior of level t is the learned p(z_t | z_{t+1}) (mu_p, logvar_p),
          not N(0, I); the estimate is log q minus log p at the same draw zs[t].
  - id: ddpm
    title: "DDPM: forward process, posterior, ancestral step"
    section: "5.1.4 Variational diffusion models"
    summary: >
      Noising x_0 in one jump, the Gaussian posterior q(x_s | x_t, x_0) that
      the reverse process imitates, and one ancestral sampling step.
    steps:
      - title: the forward process in one jump
        reading: "course Sec. 5.1.4 (the fixed linear-Gaussian encoder)"
        equation: "x_t = sqrt(alpha_bar_t) x_0 + sqrt(1 - alpha_bar_t) eps"
        hint: >
          schedule.alpha(t) is sqrt(alpha_bar_t) and schedule.sigma(t) is
          sqrt(1 - alpha_bar_t); expand(coef, x0) broadcasts a (batch,) coefficient.
      - title: the posterior coefficients
        reading: "course Eqs. (32)-(33) (the denoising terms compare against this posterior)"
        equation: "c_x0 = sqrt(ab_s) b_ts / (1 - ab_t),  c_xt = sqrt(ab_t / ab_s) (1 - ab_s) / (1 - ab_t),  var = (1 - ab_s) b_ts / (1 - ab_t)"
        hint: >
          With ab = alpha_bar and b_ts = 1 - ab_t / ab_s: sigma2_t, sigma2_s
          and beta_ts are already computed above the region. Mind the square roots.
      - title: the ancestral step
        reading: "course Sec. 5.1.4 (sampling p_theta(x_{t-1} | x_t))"
        equation: "x_s = c_x0 x0_hat + c_xt x_t + sqrt(var) z"
        hint: >
          The noise is scaled by the standard deviation sqrt(var), not by the
          variance; variance="beta" swaps in beta_{t|s} = 1 - ab_t / ab_s.
  - id: ebm
    title: "EBM: the contrastive-divergence loss"
    section: "5.2 Energy-based models (EBM)"
    summary: >
      The loss whose gradient is the CD estimate of grad log p_theta: up at the
      data, down at the negatives, with the negatives held fixed.
    steps:
      - title: the contrastive-divergence loss
        reading: "course Eqs. (41)-(42)"
        equation: "L = mean f(x') - mean f(x) + alpha (mean f(x)^2 + mean f(x')^2)"
        hint: >
          f is the log-density up to a constant (not an energy): minimising L
          raises f at the data and lowers it at the negatives.
      - title: negatives without autograd history
        reading: "course Eq. (42): x_sample is a fixed draw"
        equation: "grad_theta L = E_neg[grad_theta f(x')] - E_data[grad_theta f(x)],  x' held fixed"
        hint: >
          The negatives came out of an MCMC run; the gradient must not flow
          back through them: detach them.
  - id: score
    title: "Score matching and the predictor-corrector step"
    section: "5.3 Sampling score-based generative models"
    summary: >
      Train a score network without knowing the density (denoising score
      matching with lambda(sigma) = sigma^2), then sample with the
      predictor-corrector scheme: Langevin corrector steps whose size follows a
      signal-to-noise ratio, through the core's Langevin rule.
    steps:
      - title: the denoising score-matching loss
        reading: "course Eqs. (43)-(46) (the score s_theta, here learned by denoising score matching; Vincent 2011)"
        equation: "l = 1/2 lambda(t) ||s(x_t, t) + z / sigma_t||^2 = 1/2 (lambda / sigma^2) ||sigma s + z||^2,  x_t = alpha x_0 + sigma z"
        hint: >
          The target is grad log q(x_t | x_0) = -z / sigma, so s + z / sigma
          vanishes at the optimum. With lambda = sigma^2 the per-level factor
          lambda / sigma^2 is 1; keep the 1/2 and sum over all but the batch dim (_sum_dims).
      - title: the corrector's step size from the signal-to-noise ratio
        reading: "course Eq. (47) (the step c of Langevin sampling); Song et al. 2021, Alg. 4-5"
        equation: "h = 2 alpha (snr ||z|| / ||s||)^2   (norms per chain, averaged over chains)"
        hint: >
          The ratio is noise norm over score norm, and it is squared. A zero
          score gives no step (return a zero tensor rather than dividing by 0).
      - title: the Langevin corrector step
        reading: "course Eq. (47) with h = c from the signal-to-noise ratio"
        equation: "x' = x + h s + sqrt(2h) z"
        hint: >
          Reuse the core: snr_step_size(score, noise, snr, alpha) gives h, and
          langevin_update(x, score, h, noise) takes the step.
