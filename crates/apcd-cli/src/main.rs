//! `apcd`: learn policies from feature-only demonstrations (docs/derivation.md §6) and simulate them.
//!
//! Every subcommand is a module with an `Args` struct (clap derive) and a
//! `run(&Args) -> anyhow::Result<()>`; `main` parses the command line, dispatches, and
//! turns any error into one line `apcd: error: <message>` on standard error and exit code
//! 1. Usage errors keep clap's exit code 2 but are also printed as one line.

mod arm;
mod coverage;
mod cv;
mod cv_nonlinear;
mod evaluate;
mod evaluate_nonlinear;
mod evaluate_paths;
mod joint_limits;
mod learn;
mod output_dir;
mod outputs;
mod progress;
mod reproduce;
mod rollout;
mod tune;
mod tune_heldout;

use std::process::ExitCode;

use clap::{CommandFactory, Parser, Subcommand};

const LONG_ABOUT: &str = "\
Imitation learning from feature-only demonstrations with a posteriori control
distributions (APCD): a student that knows its own model (linear-Gaussian, discrete, or
a nonlinear planar arm or pendulum) learns a time-varying stochastic policy from recorded
features (no states, no actions).
`apcd reproduce` runs the paper's experiment end to end (`--experiment arm`: a 2-link
arm under an iLQR teacher).

Files (the README describes them in full):
  model           JSON: horizon, state_dim, action_dim, feature_dim, initial {mean, cov},
                  transition {F, f, Q}, prior {K, k, S}, emission {G, g, R}; each matrix
                  or vector is one value or {\"per_step\": [...]}; f, k, g, K default to 0.
  demonstrations  .json {\"sequences\": [[row_0, ..., row_T], ...]}, null = missing;
                  .npy float64/float32 array (N, T+1, p), NaN = missing;
                  .csv with header sequence,step,z0,...; empty field = missing.
  model (discrete) JSON {\"kind\": \"discrete\", horizon, states, actions, features,
                  initial [X], transition [X][U][X'], prior [X][U], emission [X][U][Z]};
                  its demonstrations: .json {\"sequences\": [[z_0, ...]]} or .csv
                  sequence,step,z (symbols, null / empty = missing).
  model (nonlinear) JSON {\"kind\": \"planar_arm\"} or {\"kind\": \"pendulum\"} (see
                  `apcd learn --help`).
  policy          written by `apcd learn`: JSON, or .npz (linear-Gaussian models).
  rollout         written by `apcd rollout`: states (R, T+1, n), actions (R, T+1, m),
                  features (R, T+1, p) as float64 arrays (discrete models: int64 indices,
                  (R, T+1) each), in one .npz or a directory of .npy files.

Errors are reported as one line `apcd: error: <message>` naming the file, the field and
the step, with exit code 1 (2 for command-line usage errors).";

/// The command line.
#[derive(Debug, Parser)]
#[command(
    name = "apcd",
    version,
    about = "Learn policies from feature-only demonstrations (APCD)",
    long_about = LONG_ABOUT,
    propagate_version = true
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

/// The subcommands.
#[derive(Debug, Subcommand)]
enum Command {
    /// Learn a policy (natural or vanilla APCD) from a model and demonstrations.
    #[command(long_about = learn::LONG_ABOUT)]
    Learn(learn::Args),
    /// Simulate a learned policy in its model (states, actions, features as .npy or .npz).
    #[command(long_about = rollout::LONG_ABOUT)]
    Rollout(rollout::Args),
    /// Reproduce the paper's experiment (LQER teacher, sweep, figures), or the arm experiment.
    #[command(long_about = reproduce::LONG_ABOUT)]
    Reproduce(reproduce::Args),
    /// Tune sigma2 and noise factors by the evidence of the demonstrations.
    #[command(long_about = tune::LONG_ABOUT)]
    Tune(tune::Args),
    /// Score a learned policy on (held-out) demonstrations.
    #[command(long_about = evaluate::LONG_ABOUT)]
    Evaluate(evaluate::Args),
    /// Cross-validate learning (leave-one-out or K-fold, tuning inside each fold).
    #[command(long_about = cv::LONG_ABOUT)]
    Cv(cv::Args),
}

fn run(cli: &Cli) -> anyhow::Result<()> {
    match &cli.command {
        Command::Learn(args) => learn::run(args),
        Command::Rollout(args) => rollout::run(args),
        Command::Reproduce(args) => reproduce::run(args),
        Command::Tune(args) => tune::run(args),
        Command::Evaluate(args) => evaluate::run(args),
        Command::Cv(args) => cv::run(args),
    }
}

/// One line: the lines of a multi-line message joined.
fn one_line(s: &str) -> String {
    s.lines()
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .collect::<Vec<_>>()
        .join(" ")
}

/// The error and its causes joined by ": ", leaving out a cause whose text the message
/// already contains (the format errors include their sources' text).
fn error_line(e: &anyhow::Error) -> String {
    let mut msg = String::new();
    for cause in e.chain() {
        let text = cause.to_string();
        if msg.is_empty() {
            msg = text;
        } else if !msg.contains(&text) {
            msg.push_str(": ");
            msg.push_str(&text);
        }
    }
    one_line(&msg)
}

/// A clap usage error as one line: clap's message without the usage block and the
/// "For more information" tip, then a pointer to `--help`.
fn usage_error_line(e: &clap::Error) -> String {
    let rendered = e.render().to_string();
    let mut parts = Vec::new();
    for line in rendered.lines() {
        let l = line.trim();
        if l.starts_with("Usage:") || l.starts_with("For more information") {
            break;
        }
        if !l.is_empty() {
            parts.push(l.strip_prefix("error: ").unwrap_or(l).to_string());
        }
    }
    format!("{} (see 'apcd --help')", parts.join(" "))
}

/// On SIGINT, SIGTERM or SIGHUP: remove the temporary files of unfinished atomic writes (a
/// large policy being written, a `reproduce` directory being assembled), say so in one line
/// and exit with the shell's status for an interrupt (130).
fn install_interrupt_cleanup() {
    let installed = ctrlc::set_handler(|| {
        eprintln!("apcd: interrupted; unfinished output removed");
        output_dir::exit_removing_unfinished(130);
    });
    if let Err(e) = installed {
        eprintln!("apcd: warning: cannot handle interrupts ({e}); an interrupted write may leave a temporary file");
    }
}

fn main() -> ExitCode {
    install_interrupt_cleanup();
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => {
            use clap::error::ErrorKind;
            match e.kind() {
                // Help and version go to standard output with exit code 0.
                ErrorKind::DisplayHelp | ErrorKind::DisplayVersion => e.exit(),
                ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand => {
                    let names: Vec<String> = Cli::command()
                        .get_subcommands()
                        .map(|c| c.get_name().to_string())
                        .collect();
                    eprintln!(
                        "apcd: error: no command given (commands: {}; see 'apcd --help')",
                        names.join(", ")
                    );
                    return ExitCode::from(2);
                }
                _ => {
                    eprintln!("apcd: error: {}", usage_error_line(&e));
                    return ExitCode::from(2);
                }
            }
        }
    };
    match run(&cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("apcd: error: {}", error_line(&e));
            ExitCode::from(1)
        }
    }
}
