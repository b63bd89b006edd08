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
    let choice = match &cli.port {
        Some(path) => LinkChoice::Serial {
            path: path.clone(),
            baud: cli.baud,
        },
        None => LinkChoice::Sim,
    };
    match roboevi::console::terminal::run_console(&config, cli.key_release, choice) {
        Ok(s) => {
            println!(
                "roboevi: session ended at depth {:+.2} mm, angle {:+.1} deg, {} handovers, {} faults",
                s.depth_mm, s.angle_deg, s.handovers, s.faults
            );
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("roboevi: {e}");
            ExitCode::from(1)
        }
    }
}
