use clap::Parser;
use clap::error::ErrorKind;
use roboevi::cli::{self, Cli};
use std::process::ExitCode;

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => return clap_error(e),
    };
    if cli.command.is_none() {
        return console(&cli);
    }
    if let Some(roboevi::cli::Command::Replay(args)) = &cli.command {
        return replay(args);
    }
    let mut stdout = std::io::stdout().lock();
    match cli::run(&cli, &mut stdout) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            for line in e.to_string().lines() {
                eprintln!("roboevi: {line}");
            }
            ExitCode::from(e.exit_code())
        }
    }
}

/// Help and version go to stdout as clap prints them; a usage error is one
/// line on stderr.
fn clap_error(e: clap::Error) -> ExitCode {
    match e.kind() {
        ErrorKind::DisplayHelp | ErrorKind::DisplayVersion => {
            let _ = e.print();
            ExitCode::SUCCESS
        }
        _ => {
            // clap's first paragraph, folded onto one line: the message and
            // the arguments it names.
            let rendered = e.render().to_string();
            let message = rendered
                .lines()
                .take_while(|l| !l.trim().is_empty())
                .map(str::trim)
                .collect::<Vec<_>>()
                .join(" ");
            let message = message.strip_prefix("error: ").unwrap_or(&message);
            eprintln!("roboevi: {message} (see 'roboevi --help')");
            ExitCode::from(2)
        }
    }
}

/// The console on the simulated robot.
fn console(cli: &Cli) -> ExitCode {
    // Installed before the terminal is set up, so that the console's own
    // panic hook (halt the robot, restore the terminal) runs first.
    let _ = color_eyre::install();
    let config = match cli::load_config(cli) {
        Ok(c) => c,
        Err(e) => {
            for line in e.to_string().lines() {
                eprintln!("roboevi: {line}");
            }
            return ExitCode::from(e.exit_code());
        }
    };
    use roboevi::console::terminal::LinkChoice;
    let choice = match (&cli.port, &cli.connect) {
        (Some(path), _) => LinkChoice::Serial {
            path: path.clone(),
            baud: cli.baud,
        },
        (None, Some(endpoint)) => {
            use roboevi::remote::Role;
            if let Err(e) = roboevi::remote::check_endpoint(endpoint) {
                eprintln!("roboevi: --connect: {e}");
                return ExitCode::from(2);
            }
            LinkChoice::Remote(roboevi::remote::ConnectOptions {
                endpoint: endpoint.clone(),
                robot: cli.robot.clone(),
                role: if cli.observe {
                    Role::Observer
                } else if cli.bedside {
                    Role::Bedside
                } else {
                    Role::Remote
                },
                answer_within: std::time::Duration::from_secs(5),
            })
        }
        (None, None) => LinkChoice::Sim,
    };
    let record = match cli.record_dir() {
        Ok(r) => r,
        Err(e) => {
            eprintln!("roboevi: {e}");
            return ExitCode::from(e.exit_code());
        }
    };
    match roboevi::console::terminal::run_console(
        &config,
        cli.key_release,
        choice,
        record.as_deref(),
    ) {
        Ok(s) => {
            match &s.recording {
                Some((path, Ok(()))) => println!("roboevi: recorded to {}", path.display()),
                Some((path, Err(e))) => eprintln!("roboevi: recording {}: {e}", path.display()),
                None => {}
            }
            println!(
                "roboevi: session ended at depth {:+.2} mm, angle {:+.1} deg, {} handovers, {} faults",
                s.depth_mm, s.angle_deg, s.handovers, s.faults
            );
            match s.signal {
                None => ExitCode::SUCCESS,
                Some((sig, in_exchange)) => {
                    eprintln!("roboevi: ended by {}: axes at rest, grips kept", sig.name());
                    if in_exchange {
                        let (a, b) = s.grips.unwrap_or(("unknown", "unknown"));
                        eprintln!(
                            "roboevi: an instrument exchange was open: the grippers are left as they are (cart A {a}, cart B {b}); the instrument may be unheld"
                        );
                    }
                    // The shell's convention for a death by signal.
                    ExitCode::from((128 + sig.number()) as u8)
                }
            }
        }
        Err(e) => {
            eprintln!("roboevi: {e}");
            ExitCode::from(1)
        }
    }
}

/// A recording played back on the console screen.
fn replay(args: &roboevi::cli::ReplayArgs) -> ExitCode {
    let _ = color_eyre::install();
    match roboevi::console::replay::run_terminal(&args.file, args.speed) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("roboevi: {e}");
            ExitCode::from(1)
        }
    }
}
