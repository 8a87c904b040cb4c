//! fleetd's binary: parse the command line, set up logging, hand over to the library.

use anyhow::{Context, bail};
use clap::{Parser, Subcommand};
use fleetd::auth::{Role, create_token, parse_duration_s};
use fleetd::config::Config;
use fleetd::db::Store;

/// The sustain fleet back-end. Configuration comes from environment variables (docs/FLEETD.md).
#[derive(Debug, Parser)]
#[command(name = "fleetd", version)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Migrate the database and serve (the default).
    Serve,
    /// Migrate the database and exit.
    Migrate,
    /// Manage bearer tokens.
    Token {
        #[command(subcommand)]
        action: TokenCommand,
    },
}

#[derive(Debug, Subcommand)]
enum TokenCommand {
    /// Create a token and print it (only its hash is stored).
    Create {
        /// operator, rider or bike.
        #[arg(long)]
        role: String,
        /// The rider of a rider token.
        #[arg(long)]
        rider: Option<String>,
        /// The bike of a bike token.
        #[arg(long)]
        bike: Option<String>,
        /// Lifetime such as 30d, 12h, 15m (default: no expiry).
        #[arg(long)]
        expires_in: Option<String>,
    },
    /// Revoke a token, by its id or by the token itself.
    Revoke {
        /// Token id (tok_…) or the secret.
        token: String,
    },
}

fn init_logging(json: bool) {
    let filter = tracing_subscriber::EnvFilter::try_from_env("RUST_LOG")
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info,sqlx=warn,tower_http=info"));
    let b = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr);
    if json {
        b.json().init();
    } else {
        b.init();
    }
}

async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => {}
        _ = term => {}
    }
}

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    let config = Config::from_env().context("reading the configuration")?;
    init_logging(config.log_json);
    match cli.command.unwrap_or(Command::Serve) {
        Command::Serve => fleetd::serve(config, shutdown_signal()).await,
        Command::Migrate => {
            let store = Store::connect(&config.database_url).await?;
            store.migrate().await?;
            Ok(())
        }
        Command::Token { action } => {
            let store = Store::connect(&config.database_url)
                .await
                .context("connecting to the database")?;
            store.migrate().await.context("migrating the database")?;
            match action {
                TokenCommand::Create {
                    role,
                    rider,
                    bike,
                    expires_in,
                } => {
                    let role =
                        Role::parse(&role).context("--role must be operator, rider or bike")?;
                    match (role, &rider, &bike) {
                        (Role::Operator, None, None)
                        | (Role::Rider, Some(_), None)
                        | (Role::Bike, None, Some(_)) => {}
                        _ => bail!(
                            "a rider token needs --rider, a bike token --bike, an operator token neither"
                        ),
                    }
                    let expires = match expires_in {
                        None => None,
                        Some(e) => Some(
                            parse_duration_s(&e)
                                .context("--expires-in: like 30d, 12h, 15m or seconds")?,
                        ),
                    };
                    let t = create_token(&store, role, rider.as_deref(), bike.as_deref(), expires)
                        .await
                        .context("storing the token (does the rider or bike exist, and is it in service?)")?;
                    eprintln!("created token {} ({})", t.id, role.as_str());
                    println!("{}", t.token);
                }
                TokenCommand::Revoke { token } => {
                    let key = if token.starts_with("sus_") {
                        fleetd::auth::hash_token(&token)
                    } else {
                        token
                    };
                    if !store
                        .revoke_token(&key, chrono::Utc::now().timestamp_millis())
                        .await?
                    {
                        bail!("no live token with this id");
                    }
                    eprintln!("revoked");
                }
            }
            store.close().await;
            Ok(())
        }
    }
}
