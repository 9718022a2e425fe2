# Two replicas of the service on one PostgreSQL database, for trying replication locally:
#   docker compose -f deploy/compose.yaml up --build
# then write through one replica (port 8081) and read through the other (port 8082). The API
# token and the connection string are Docker secrets (files), as in Kubernetes; the ones here
# are for a local trial only. Stop the database (`docker compose -f deploy/compose.yaml stop
# db`) to see queries still answered, writes answered 503 and /readyz report the store gone;
# start it again and writes resume.
name: clearance

services:
  db:
    image: postgres:16
    environment:
      POSTGRES_USER: clearance
      POSTGRES_PASSWORD_FILE: /run/secrets/db_password
      POSTGRES_DB: clearance
    secrets:
      - db_password
    volumes:
      - db-data:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD", "pg_isready", "-U", "clearance", "-d", "clearance"]
      interval: 2s
      timeout: 3s
      retries: 30

  replica-a:
    build:
      context: ..
      dockerfile: deploy/Dockerfile
    image: clearance:0.1.0
    command:
      - serve
      - --listen
      - 0.0.0.0:8080
      - --store-file
      - /run/secrets/store_url
      - --api-token-file
      - /run/secrets/api_token
      - --log-format
      - json
    secrets:
      - store_url
      - api_token
    read_only: true
    tmpfs:
      - /tmp
    depends_on:
      db:
        condition: service_healthy
    ports:
      - "127.0.0.1:8081:8080"

  replica-b:
    build:
      context: ..
      dockerfile: deploy/Dockerfile
    image: clearance:0.1.0
    command:
      - serve
      - --listen
      - 0.0.0.0:8080
      - --store-file
      - /run/secrets/store_url
      - --api-token-file
      - /run/secrets/api_token
      - --log-format
      - json
    secrets:
      - store_url
      - api_token
    read_only: true
    tmpfs:
      - /tmp
    depends_on:
      db:
        condition: service_healthy
    ports:
      - "127.0.0.1:8082:8080"

secrets:
  db_password:
    file: ./compose/db_password
  store_url:
    file: ./compose/store_url
  api_token:
    file: ./compose/api_token

volumes:
  db-data:
