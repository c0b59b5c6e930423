# Typical mistakes, each a find/replace inside one region. The checker must
# fail the step and print "looks like: <name>". A `find` that no longer occurs
# in its region exactly once makes the mutant stale, which fails the test suite.
mutants:
  - {step: brownian.1, name: "noise scaled by dt instead of sqrt(dt)", find: "dt ** 0.5", replace: "dt"}
  - {step: brownian.1, name: "drift not multiplied by dt", find: "drift * dt", replace: "drift"}
  - {step: brownian.1, name: "diffusion g left out of the noise term", find: "diffusion * dt ** 0.5", replace: "dt ** 0.5"}
  - {step: brownian.2, name: "scale ignored (diffusion 1)", find: "zero, scale, times", replace: "zero, 1.0, times"}
  - {step: brownian.2, name: "the identity as drift instead of zero", find: "torch.zeros_like(x)", replace: "x"}

  - {step: mh.1, name: "Hastings term with q's arguments swapped", find: "log_ratio + log_q_backward - log_q_forward", replace: "log_ratio + log_q_forward - log_q_backward"}
  - {step: mh.1, name: "Hastings term left out", find: "log_ratio = log_ratio + log_q_backward - log_q_forward", replace: "pass"}
  - {step: mh.1, name: "ratio upside down (old minus new)", find: "log_prob_new - log_prob_old", replace: "log_prob_old - log_prob_new"}
  - {step: mh.2, name: "acceptance probability not capped at 1", find: "torch.exp(torch.clamp(log_ratio, max=0.0))", replace: "torch.exp(log_ratio)"}
  - {step: mh.2, name: "accepts when log u > log a (test reversed)", find: "log_uniform < log_ratio", replace: "log_uniform > log_ratio"}
  - {step: mh.2, name: "log u compared with a instead of log a", find: "log_uniform < log_ratio", replace: "log_uniform < torch.exp(log_ratio)"}

  - {step: langevin.1, name: "noise sqrt(h) instead of sqrt(2h)", find: "(2.0 * step_size) ** 0.5", replace: "step_size ** 0.5"}
  - {step: langevin.1, name: "noise 2h instead of sqrt(2h)", find: "(2.0 * step_size) ** 0.5", replace: "(2.0 * step_size)"}
  - {step: langevin.1, name: "score subtracted (a gradient-descent sign)", find: "x + step_size * score", replace: "x - step_size * score"}
  - {step: langevin.2, name: "divided by 2h (the variance) instead of 4h", find: "-4.0 * step_size", replace: "-2.0 * step_size"}
  - {step: langevin.2, name: "score term with the wrong sign", find: "x_from - step_size * score_from", replace: "x_from + step_size * score_from"}
  - {step: langevin.3, name: "forward and backward proposal terms swapped", find: "langevin_log_density(x, y, s_y, h),\n                                         langevin_log_density(y, x, state.score, h)", replace: "langevin_log_density(y, x, state.score, h),\n                                         langevin_log_density(x, y, s_y, h)"}
  - {step: langevin.3, name: "backward term with the old point's score", find: "langevin_log_density(x, y, s_y, h)", replace: "langevin_log_density(x, y, state.score, h)"}

  - {step: annealed.1, name: "score not divided by the temperature", find: "score / temperature", replace: "score"}
  - {step: annealed.1, name: "score multiplied by the temperature", find: "score / temperature", replace: "score * temperature"}
  - {step: annealed.1, name: "step tau instead of tau^2 / 2", find: "0.5 * tau * tau", replace: "tau"}
  - {step: annealed.2, name: "ratio to sigma_min not squared", find: "(levels / s.min()) ** 2", replace: "levels / s.min()"}
  - {step: annealed.2, name: "relative to the largest sigma instead of the smallest", find: "s.min()", replace: "s.max()"}

  - {step: hmc.1, name: "full kicks at both ends instead of half kicks", find: "half = 0.5 * step_size", replace: "half = step_size"}
  - {step: hmc.1, name: "final half kick missing", find: "lp, s = grad_fn(x)\n    p = _axpy(p, half, s)", replace: "lp, s = grad_fn(x)"}
  - {step: hmc.2, name: "momentum not flipped", find: "return y, -q", replace: "return y, q"}
  - {step: hmc.2, name: "position negated instead of the momentum", find: "return y, -q", replace: "return -y, q"}
  - {step: hmc.3, name: "kinetic energy left out of the test", find: "metropolis_log_ratio(lp_y - k1, state.log_prob - k0)", replace: "metropolis_log_ratio(lp_y, state.log_prob)"}
  - {step: hmc.3, name: "kinetic energy added to log p instead of subtracted", find: "lp_y - k1, state.log_prob - k0", replace: "lp_y + self.metric.kinetic(p1), state.log_prob + k0"}
  - {step: hmc.3, name: "end and start swapped", find: "metropolis_log_ratio(lp_y - k1, state.log_prob - k0)", replace: "metropolis_log_ratio(state.log_prob - k0, lp_y - k1)"}

  - {step: pathtrace.1, name: "disk radius u0 instead of sqrt(u0)", find: "r = torch.sqrt(u[..., 0])", replace: "r = u[..., 0]"}
  - {step: pathtrace.1, name: "angle pi u1 (half the circle)", find: "2.0 * math.pi * u[..., 1]", replace: "math.pi * u[..., 1]"}
  - {step: pathtrace.1, name: "height 1 - u0 instead of sqrt(1 - u0)", find: "torch.sqrt(torch.clamp(1.0 - u[..., 0], min=0.0))", replace: "torch.clamp(1.0 - u[..., 0], min=0.0)"}
  - {step: pathtrace.2, name: "balance heuristic (first powers) instead of squares", find: "1.0 + r * r", replace: "1.0 + r"}
  - {step: pathtrace.2, name: "the other technique's weight b^2 / (a^2 + b^2)", find: "1.0 / (1.0 + r * r)", replace: "r * r / (1.0 + r * r)"}
  - {step: pathtrace.2, name: "exponent 3 instead of 2", find: "1.0 + r * r", replace: "1.0 + r * r * r"}
  - {step: pathtrace.3, name: "throughput multiplied by q instead of divided", find: "beta / q.clamp_min(1e-30)[:, None]", replace: "beta * q[:, None]"}
  - {step: pathtrace.3, name: "divided by 1 - q instead of q", find: "beta / q.clamp_min(1e-30)[:, None]", replace: "beta / (1 - q)[:, None]"}
  - {step: pathtrace.3, name: "survives when u > q (test reversed)", find: "u < q", replace: "u > q"}

  - {step: pssmlt.1, name: "not wrapped to [0, 1)", find: "return _wrap_(offset.copysign_(sign).add_(u))", replace: "return offset.copysign_(sign).add_(u)"}
  - {step: pssmlt.1, name: "always a positive offset (no random sign)", find: "offset.copysign_(sign).add_(u)", replace: "offset.add_(u)"}
  - {step: pssmlt.1, name: "exponent with the wrong sign (offsets from s2 up to s2^2 / s1)", find: "xi.mul_(-math.log(self.s2 / self.s1))", replace: "xi.mul_(math.log(self.s2 / self.s1))"}
  - {step: pssmlt.1, name: "xi not reduced mod 1 (xi = 2r)", find: "xi = (r * 2.0).frac_()", replace: "xi = r * 2.0"}
  - {step: pssmlt.1, name: "s1 in place of s2 (offsets from s1 down to s1^2 / s2)", find: ".exp_().mul_(self.s2)", replace: ".exp_().mul_(self.s1)"}
  - {step: pssmlt.2, name: "weights swapped: a for the current state, 1 - a for the proposal", find: "w_x = (1.0 - a) / c_x.double()\n    w_y = torch.where(c_y > 0, a / c_y", replace: "w_x = a / c_x.double()\n    w_y = torch.where(c_y > 0, (1.0 - a) / c_y"}
  - {step: pssmlt.2, name: "luminance not divided out (weights 1 - a and a)", find: "return w_x, w_y", replace: "return 1.0 - a, torch.where(c_y > 0, a, 0.0)"}
  - {step: pssmlt.2, name: "the proposal's weight over the current state's c", find: "a / c_y.double().clamp_min(1e-300)", replace: "a / c_x.double()"}
  - {step: pssmlt.3, name: "b from the sum of c, not the mean", find: "b = float(c.mean())", replace: "b = float(c.sum())"}
  - {step: pssmlt.3, name: "b as the mean over paths with c > 0 only", find: "b = float(c.mean())", replace: "b = float(c[c > 0].mean())"}
  - {step: pssmlt.3, name: "standard error not divided by sqrt(passes)", find: "per_pass.std() / math.sqrt(passes)", replace: "per_pass.std()"}
  - {step: pssmlt.3, name: "i.i.d. error over n instead of sqrt(n)", find: "c.std() / math.sqrt(n)", replace: "c.std() / n"}

  - {step: sgld.1, name: "minibatch sum not scaled by N / n", find: "(float(num_data) / n) * ", replace: ""}
  - {step: sgld.1, name: "minibatch mean instead of (N / n) times the sum", find: "(float(num_data) / n) * log_likelihood.sum(-1)", replace: "log_likelihood.mean(-1)"}
  - {step: sgld.1, name: "prior scaled by N / n too", find: "-log_prior - (float(num_data) / n) * log_likelihood.sum(-1)", replace: "-(float(num_data) / n) * (log_prior + log_likelihood.sum(-1))"}
  - {step: sgld.2, name: "h = lr instead of lr / 2 (noise sqrt(2 lr))", find: "0.5 * group[\"lr\"]", replace: "group[\"lr\"]"}
  - {step: sgld.2, name: "gradient ascent: score +grad instead of -grad", find: "langevin_update(p, -grad", replace: "langevin_update(p, grad"}
  - {step: sgld.2, name: "noise left out (plain SGD)", find: "group[\"lr\"], noise)", replace: "group[\"lr\"], 0.0 * noise)"}

  - {step: vae.1, name: "exp(logvar), the variance, used as the standard deviation", find: "torch.exp(0.5 * logvar)", replace: "torch.exp(logvar)"}
  - {step: vae.1, name: "logvar used as the standard deviation", find: "torch.exp(0.5 * logvar)", replace: "logvar"}
  - {step: vae.1, name: "mean left out", find: "return mu + ", replace: "return "}
  - {step: vae.2, name: "the -1 left out", find: " - 1.0).sum(-1)", replace: ").sum(-1)"}
  - {step: vae.2, name: "squared mean difference not divided by the prior variance", find: "(logvar_q.exp() + (mu_q - mu_p) ** 2)\n                  * torch.exp(-logvar_p)", replace: "logvar_q.exp() * torch.exp(-logvar_p) + (mu_q - mu_p) ** 2"}
  - {step: vae.3, name: "KL added instead of subtracted", find: "log_px.mean(0) - kl", replace: "log_px.mean(0) + kl"}
  - {step: vae.3, name: "reconstruction summed over the draws, not averaged", find: "log_px.mean(0)", replace: "log_px.sum(0)"}
  - {step: vae.4, name: "sign flipped: log p - log q", find: "kls.append(log_q - log_p)", replace: "kls.append(log_p - log_q)"}
  - {step: vae.4, name: "N(0, I) instead of the learned prior p(z_1 | z_2)", find: "log_normal(zs[t], mu_p, logvar_p)", replace: "log_normal(zs[t], torch.zeros_like(zs[t]), torch.zeros_like(zs[t]))"}
  - {step: vae.4, name: "closed-form KL to N(0, I) instead of the learned prior", find: "kls.append(log_q - log_p)", replace: "kls.append(kl_normal(*qs[t]))"}

  - {step: ddpm.1, name: "alpha_bar and 1 - alpha_bar without square roots", find: "expand(schedule.alpha(t), x0) * x0 + expand(schedule.sigma(t), x0) * noise", replace: "expand(schedule.alpha_bar(t), x0) * x0 + expand(schedule.sigma2(t), x0) * noise"}
  - {step: ddpm.1, name: "coefficients of x0 and noise swapped", find: "expand(schedule.alpha(t), x0) * x0 + expand(schedule.sigma(t), x0) * noise", replace: "expand(schedule.sigma(t), x0) * x0 + expand(schedule.alpha(t), x0) * noise"}
  - {step: ddpm.1, name: "x0 not scaled (variance-exploding)", find: "expand(schedule.alpha(t), x0) * x0", replace: "x0"}
  - {step: ddpm.2, name: "square root missing on alpha_bar_s in c_x0", find: "torch.exp(0.5 * log_alpha_bar_s)", replace: "torch.exp(log_alpha_bar_s)"}
  - {step: ddpm.2, name: "variance beta_{t|s} instead of the posterior's", find: "variance = sigma2_s / sigma2_t * beta_ts", replace: "variance = beta_ts"}
  - {step: ddpm.3, name: "noise scaled by the variance, not its square root", find: "math.sqrt(float(var)) * noise", replace: "float(var) * noise"}
  - {step: ddpm.3, name: "noise left out", find: "x = x + math.sqrt(float(var)) * noise", replace: "x = x + 0.0 * noise"}
  - {step: ddpm.3, name: "coefficients of x0 and x_t swapped", find: "float(c_x0) * x0 + float(c_xt) * x_t", replace: "float(c_xt) * x0 + float(c_x0) * x_t"}

  - {step: ebm.1, name: "sign flipped: data minus negatives", find: "loss = f_neg.mean() - f_data.mean()", replace: "loss = f_data.mean() - f_neg.mean()"}
  - {step: ebm.1, name: "regularizer left out", find: "loss = loss + energy_reg", replace: "loss = loss + 0.0 * energy_reg"}
  - {step: ebm.1, name: "regularizer on the data energies only", find: "(f_data * f_data).mean() + (f_neg * f_neg).mean()", replace: "(f_data * f_data).mean()"}
  - {step: ebm.2, name: "negatives not detached: the gradient flows through the MCMC samples", find: "self.flatten(negatives, \"negatives\").detach()", replace: "self.flatten(negatives, \"negatives\")"}

  - {step: mc.1, name: "the standard deviation itself, not divided by sqrt(N)", find: "values.std(0) / n ** 0.5", replace: "values.std(0)"}
  - {step: mc.1, name: "divided by N instead of sqrt(N)", find: "n ** 0.5", replace: "n"}
  - {step: mc.1, name: "the variance over N (no square root)", find: "values.std(0) / n ** 0.5", replace: "values.var(0) / n"}
  - {step: mc.2, name: "weights q / p instead of p / q", find: "log_p - log_q", replace: "log_q - log_p"}
  - {step: mc.2, name: "weights left out", find: "values * w.reshape", replace: "values + 0 * w.reshape"}
  - {step: mc.2, name: "weights not exponentiated (log p - log q used as w)", find: "torch.exp(log_p - log_q)", replace: "(log_p - log_q)"}
  - {step: mc.3, name: "plain mean, weights ignored", find: "return (weights.reshape(weights.shape + (1,) * (values.dim() - 1)) * values).sum(0)", replace: "return values.mean(0)"}
  - {step: mc.3, name: "normalised over the wrong axis or by N", find: "* values).sum(0)", replace: "* values).mean(0)"}

  - {step: score.1, name: "score matched to +z / sigma (sign of the target)", find: "expand(std, s) * s + z", replace: "expand(std, s) * s - z"}
  - {step: score.1, name: "the factor 1/2 left out", find: "return 0.5 * w * ", replace: "return w * "}
  - {step: score.1, name: "score not scaled by sigma (the norm of s + z)", find: "(expand(std, s) * s + z) ** 2", replace: "(s + z) ** 2"}
  - {step: score.1, name: "lambda applied on top of the sigma scaling (weight sigma^4)", find: "w = (_weight(sde, t, weighting) / sde.sigma2(t)).to(x0.dtype)", replace: "w = _weight(sde, t, weighting).to(x0.dtype)"}
  - {step: score.1, name: "sigma^2 weighting whatever `weighting` says", find: "_weight(sde, t, weighting)", replace: "sde.sigma2(t)"}
  - {step: score.2, name: "snr ratio not squared", find: "(snr * z / g) ** 2", replace: "(snr * z / g)"}
  - {step: score.2, name: "ratio upside down (score norm over noise norm)", find: "snr * z / g", replace: "snr * g / z"}
  - {step: score.2, name: "alpha left out", find: "2.0 * alpha * ", replace: "2.0 * "}
  - {step: score.2, name: "factor 2 left out", find: "2.0 * alpha * ", replace: "alpha * "}
  - {step: score.3, name: "step h = snr (no signal-to-noise rule)", find: "h = snr_step_size(score, noise, snr, alpha)", replace: "h = snr"}
  - {step: score.3, name: "score subtracted (a gradient-descent sign)", find: "langevin_update(x, score, h, noise)", replace: "langevin_update(x, -score, h, noise)"}
  - {step: score.3, name: "noise left out", find: "h, noise)", replace: "h, 0.0 * noise)"}
  - {step: score.3, name: "the SDE's alpha_i left out of the step", find: "snr, alpha)", replace: "snr)"}
